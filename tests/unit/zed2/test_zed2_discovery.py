from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from robotstack.cli.zed2 import zed2
from robotstack.drivers.zed2.capture import CaptureError
from robotstack.drivers.zed2.discovery import scan
from robotstack.drivers.zed2.sources import discovering_factory


def _node(
    root: Path, name: str, modalias: str | None, *, index: str = "0", usb: str = "1-1",
    serial: str | None = None, label: str = "cam",
) -> None:  # fmt: skip
    """A sysfs node like the kernel's: class/video4linux/videoN/device -> the USB interface."""
    usb_device = root / "devices" / "usb1" / usb
    interface = usb_device / f"{usb}:1.0"
    interface.mkdir(parents=True, exist_ok=True)
    if modalias is not None:
        (interface / "modalias").write_text(modalias + "\n")
    if serial is not None:
        (usb_device / "serial").write_text(serial + "\n")
    node = root / "class" / "video4linux" / name
    node.mkdir(parents=True)
    (node / "device").symlink_to(interface)
    (node / "index").write_text(index + "\n")
    (node / "name").write_text(label + "\n")


def _fake_sysfs(root: Path) -> Path:
    _node(root, "video0", "usb:v2B03pF780d0100dcEFdsc02dp01ic0Eisc01ip00in00", serial="12345",
          label="ZED 2: ZED 2")  # fmt: skip
    _node(root, "video1", "usb:v2B03pF780d0100dcEFdsc02dp01ic0Eisc01ip00in00", index="1")
    _node(root, "video2", "usb:v046Dp085Bd0016dcEFdsc02dp01ic0Eisc01ip00in00", usb="1-2",
          label="Logitech Webcam")  # fmt: skip
    _node(root, "video3", "usb:v2B03pF881d0100dcEFdsc02dp01ic03isc00ip00in00", usb="1-3")
    _node(root, "video4", "platform:vivid", usb="1-4")
    _node(root, "video5", None, usb="1-5")
    _node(root, "video10", "usb:v2B03pF682d0100dcEFdsc02dp01ic0Eisc01ip00in00", usb="1-6")
    _node(root, "video6", "usb:v2b03pf880d0100dcEFdsc02dp01ic0Eisc01ip00in00", usb="1-7")
    return root


def test_scan_finds_zed_capture_nodes_and_explains_skips(tmp_path: Path) -> None:
    result = scan(_fake_sysfs(tmp_path), dev_root="/dev")
    assert [(d.path, d.model, d.serial) for d in result.found] == [
        ("/dev/video0", "ZED2", "12345"),
        ("/dev/video6", "ZED2i", None),
        ("/dev/video10", "ZED Mini", None),
    ]
    assert result.found[0].name == "ZED 2: ZED 2"
    assert result.found[0].product_id == 0xF780
    reasons = {s.path: s.reason for s in result.skipped}
    assert "metadata" in reasons["/dev/video1"]
    assert "046d is not Stereolabs" in reasons["/dev/video2"]
    assert "f881 is not a ZED video id" in reasons["/dev/video3"]
    assert "not a USB device" in reasons["/dev/video4"]
    assert "no device/modalias" in reasons["/dev/video5"]


def test_scan_of_a_machine_without_video4linux(tmp_path: Path) -> None:
    result = scan(tmp_path)
    assert result.found == [] and result.skipped == []


def test_cli_list_reports_found_and_skipped(tmp_path: Path) -> None:
    root = _fake_sysfs(tmp_path)
    out = CliRunner().invoke(zed2, ["list", "--sysfs", str(root), "--json"])
    assert out.exit_code == 0, out.output
    payload = json.loads(out.output)
    assert [d["usb_id"] for d in payload["found"]] == ["2b03:f780", "2b03:f880", "2b03:f682"]
    assert len(payload["skipped"]) == 5
    table = CliRunner().invoke(zed2, ["list", "--sysfs", str(root)])
    assert table.exit_code == 0 and "ZED2" in table.output and "skipped" in table.output


def test_discovering_factory_rescans_on_every_open(tmp_path: Path) -> None:
    sysfs = tmp_path / "sys"
    factory = discovering_factory(sysfs, tmp_path / "dev")
    with pytest.raises(CaptureError, match="no ZED camera found"):
        factory()
    _fake_sysfs(sysfs)  # plugged in: the next open tries the node found now
    capture = factory()
    try:
        assert not capture.isOpened()  # the fake tree has no real device node
    finally:
        capture.release()
