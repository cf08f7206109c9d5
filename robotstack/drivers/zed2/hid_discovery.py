"""Find the ZED2's sensor MCU among the hidraw nodes and pair it with its video node.

The camera's sensors (IMU, magnetometer, barometer, temperatures) sit behind a HID interface of
their own, a USB device beside the UVC one: vendor 0x2b03, product 0xf781 (ZED2) or 0xf881
(ZED2i). ``/sys/class/hidraw/hidrawN/device`` is the HID device, whose ``uevent`` holds
``HID_ID=0003:00002B03:0000F781`` and ``HID_UNIQ=<USB serial>``; two levels up is the USB device
with ``serial`` and ``bcdDevice`` (the MCU firmware release, 0x0309 = 3.9). The video node with
the same USB serial is the same camera.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

from robotstack.drivers.zed2.discovery import STEREOLABS_VENDOR_ID, ZedDevice, scan

#: USB product id of the sensor interface -> camera model.
ZED_SENSOR_PRODUCTS: dict[int, str] = {0xF781: "ZED2", 0xF881: "ZED2i"}

_HID_ID = re.compile(r"^(?P<bus>[0-9A-Fa-f]+):(?P<vendor>[0-9A-Fa-f]+):(?P<product>[0-9A-Fa-f]+)$")


@dataclass(frozen=True, slots=True)
class ZedSensorDevice:
    """A ZED sensor interface: ``path`` (``/dev/hidrawN``), ``model``, USB ``product_id``, the
    USB ``serial``, the MCU ``firmware_release`` (bcdDevice; None when sysfs lacks it) and the
    ``video`` node of the same camera when one was found."""

    path: str
    model: str
    product_id: int
    serial: str | None
    firmware_release: int | None
    video: ZedDevice | None = None

    @property
    def firmware(self) -> str:
        """``major.minor`` of :attr:`firmware_release`, ``?`` when unknown."""
        if self.firmware_release is None:
            return "?"
        return f"{self.firmware_release >> 8}.{self.firmware_release & 0xFF}"


@dataclass(frozen=True, slots=True)
class SensorDiscovery:
    """Sensor interfaces found, and hidraw nodes skipped with the reason."""

    found: list[ZedSensorDevice] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)


def _read(path: Path) -> str | None:
    try:
        return path.read_text(encoding="utf-8", errors="replace").strip()
    except OSError:
        return None


def _uevent(path: Path) -> dict[str, str]:
    text = _read(path / "uevent") or ""
    return dict(line.split("=", 1) for line in text.splitlines() if "=" in line)


def _number(path: Path) -> int:
    digits = path.name.removeprefix("hidraw")
    return int(digits) if digits.isdigit() else -1


def scan_sensors(sysfs_root: Path | str = "/sys", dev_root: Path | str = "/dev") -> SensorDiscovery:
    """Scan ``<sysfs_root>/class/hidraw/hidraw*`` for ZED sensor interfaces, paired by USB
    serial with the video nodes :func:`~robotstack.drivers.zed2.discovery.scan` finds.

    Never raises for a strange node: it lands in :attr:`SensorDiscovery.skipped`.
    """
    class_dir = Path(sysfs_root) / "class" / "hidraw"
    result = SensorDiscovery()
    if not class_dir.is_dir():
        return result
    videos = {d.serial: d for d in scan(sysfs_root, dev_root).found if d.serial}
    for node in sorted(class_dir.glob("hidraw*"), key=_number):
        dev_path = str(Path(dev_root) / node.name)
        hid = node / "device"
        fields = _uevent(hid)
        match = _HID_ID.match(fields.get("HID_ID", ""))
        if match is None:
            result.skipped.append((dev_path, "no HID_ID in device/uevent"))
            continue
        vendor, product = int(match["vendor"], 16), int(match["product"], 16)
        if vendor != STEREOLABS_VENDOR_ID:
            result.skipped.append((dev_path, f"vendor {vendor:04x} is not Stereolabs"))
            continue
        model = ZED_SENSOR_PRODUCTS.get(product)
        if model is None:
            result.skipped.append(
                (dev_path, f"Stereolabs product {product:04x} is not a ZED sensor id")
            )
            continue
        usb_device = hid.resolve().parent.parent
        serial = _read(usb_device / "serial") or fields.get("HID_UNIQ") or None
        release_text = _read(usb_device / "bcdDevice")
        release = int(release_text, 16) if release_text and _is_hex(release_text) else None
        video = videos.get(serial) if serial else None
        result.found.append(ZedSensorDevice(dev_path, model, product, serial, release, video))
    return result


def _is_hex(text: str) -> bool:
    return all(c in "0123456789abcdefABCDEF" for c in text)
