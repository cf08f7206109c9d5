"""Find ZED cameras among the V4L2 nodes by their USB ids in sysfs.

Each ``/sys/class/video4linux/videoN/device/modalias`` reads like
``usb:v2B03pF780d0100dcEFdsc02dp01ic0Eisc01ip00in00`` for a USB device (vendor ``v``, product
``p``). A UVC camera registers a capture node (``index`` 0) and, on newer kernels, a metadata node
(``index`` 1) on the same interface; only capture nodes are usable.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

STEREOLABS_VENDOR_ID = 0x2B03
#: USB product id of the video interface -> camera model.
ZED_PRODUCTS: dict[int, str] = {0xF780: "ZED2", 0xF880: "ZED2i", 0xF682: "ZED Mini"}

_USB_MODALIAS = re.compile(r"^usb:v(?P<vendor>[0-9A-Fa-f]{4})p(?P<product>[0-9A-Fa-f]{4})")


@dataclass(frozen=True, slots=True)
class ZedDevice:
    """A ZED capture node: ``path`` (``/dev/videoN``), ``model``, USB ids, the V4L2 ``name`` and
    the USB ``serial`` string when sysfs has one."""

    path: str
    model: str
    vendor_id: int
    product_id: int
    name: str
    serial: str | None


@dataclass(frozen=True, slots=True)
class SkippedDevice:
    """A V4L2 node that is not a usable ZED, and why."""

    path: str
    reason: str


@dataclass(frozen=True, slots=True)
class Discovery:
    """The result of a scan: usable ZED capture nodes and the nodes skipped with their reasons."""

    found: list[ZedDevice] = field(default_factory=list)
    skipped: list[SkippedDevice] = field(default_factory=list)


def _read_attr(path: Path) -> str | None:
    try:
        return path.read_text(encoding="utf-8", errors="replace").strip()
    except OSError:
        return None


def _node_number(path: Path) -> int:
    digits = path.name.removeprefix("video")
    return int(digits) if digits.isdigit() else -1


def scan(sysfs_root: Path | str = "/sys", dev_root: Path | str = "/dev") -> Discovery:
    """Scan ``<sysfs_root>/class/video4linux/video*`` for ZED capture nodes.

    ``sysfs_root``/``dev_root`` point at a fake tree in tests. Never raises for a strange node: it
    lands in :attr:`Discovery.skipped` with the reason.
    """
    class_dir = Path(sysfs_root) / "class" / "video4linux"
    result = Discovery()
    if not class_dir.is_dir():
        return result
    for node in sorted(class_dir.glob("video*"), key=_node_number):
        dev_path = str(Path(dev_root) / node.name)
        modalias = _read_attr(node / "device" / "modalias")
        if modalias is None:
            result.skipped.append(SkippedDevice(dev_path, "no device/modalias in sysfs"))
            continue
        match = _USB_MODALIAS.match(modalias)
        if match is None:
            result.skipped.append(SkippedDevice(dev_path, f"not a USB device ({modalias[:40]})"))
            continue
        vendor, product = int(match["vendor"], 16), int(match["product"], 16)
        name = _read_attr(node / "name") or ""
        if vendor != STEREOLABS_VENDOR_ID:
            result.skipped.append(
                SkippedDevice(dev_path, f"USB vendor {vendor:04x} is not Stereolabs ({name})")
            )
            continue
        model = ZED_PRODUCTS.get(product)
        if model is None:
            result.skipped.append(
                SkippedDevice(dev_path, f"Stereolabs product {product:04x} is not a ZED video id")
            )
            continue
        index = _read_attr(node / "index")
        if index not in (None, "0"):
            result.skipped.append(
                SkippedDevice(dev_path, f"{model} node index {index} (metadata, not capture)")
            )
            continue
        usb_device = (node / "device").resolve().parent
        serial = _read_attr(usb_device / "serial")
        result.found.append(ZedDevice(dev_path, model, vendor, product, name, serial))
    return result
