"""Kernel facts the HIL suite stands on: SocketCAN vcan0 and the vivid V4L2 driver.

These tests check the interfaces, not robotstack: that frames cross process boundaries
through the kernel, that independent tools (can-utils, v4l2-ctl) interoperate with
python-can and OpenCV, that receive filters act in the kernel, and that vivid delivers
ZED2-sized side-by-side YUYV frames with monotonic buffer timestamps through OpenCV. When
one of them fails, the driver and capture HIL tests built on them cannot be trusted.

Skipped where the kernel lacks vcan0 or vivid; run them with ``tools/hil-run``.
"""

from __future__ import annotations

import itertools
import re
import shutil
import socket
import struct
import subprocess
import time
from collections.abc import Callable
from typing import Any, TypeAlias

import pytest

# The fixtures' types (HilTiming, Peer, CanUtils, VividDevice) live in tests/hil/conftest.py,
# which is not importable as a module: they are annotated as Any here.
CanUtils: TypeAlias = Any
HilTiming: TypeAlias = Any
Peer: TypeAlias = Any
VividDevice: TypeAlias = Any
SpawnPeer: TypeAlias = Callable[..., Any]

pytestmark = pytest.mark.hil

CAN_EFF_FLAG = 0x80000000
CAN_SFF_MASK = 0x7FF
CAN_FRAME = struct.Struct("=IB3x8s")  # struct can_frame: id, dlc, pad, data

# A peer in its own process: receives 0x123 on the channel, answers 0x124 with the bytes reversed.
ECHO_PEER = """
import sys
import can

channel, timeout_s = sys.argv[1], float(sys.argv[2])
filters = [{"can_id": 0x123, "can_mask": 0x7FF, "extended": False}]
with can.Bus(interface="socketcan", channel=channel, can_filters=filters) as bus:
    print("READY", flush=True)
    msg = bus.recv(timeout_s)
    if msg is None:
        print("TIMEOUT", flush=True)
        sys.exit(1)
    reply = can.Message(arbitration_id=0x124, data=bytes(reversed(msg.data)), is_extended_id=False)
    bus.send(reply)
    print(f"ECHOED {msg.arbitration_id:03X}#{bytes(msg.data).hex().upper()}", flush=True)
"""


def sff_filter(can_id: int) -> list[dict[str, Any]]:
    """A python-can filter list matching exactly one standard (11-bit) identifier."""
    return [{"can_id": can_id, "can_mask": CAN_SFF_MASK, "extended": False}]


def kernel_filters(sock: socket.socket) -> list[tuple[int, int]]:
    """The receive filters the kernel holds for a CAN_RAW socket, as (id, mask) pairs."""
    raw = sock.getsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, 8 * 64)
    return [struct.unpack_from("=II", raw, off) for off in range(0, len(raw), 8)]


def test_vcan0_is_an_up_can_link(vcan_channel: str, hil_timing: HilTiming) -> None:
    ip = shutil.which("ip")
    if ip is None:
        pytest.skip("iproute2's ip is not installed")
    out = subprocess.run(
        [ip, "-details", "link", "show", vcan_channel],
        capture_output=True,
        text=True,
        check=True,
        timeout=hil_timing.timeout(10),
    ).stdout
    assert "link/can" in out
    assert re.search(r"^\s*vcan\b", out, re.MULTILINE), out
    assert re.search(r"<[^>]*\bUP\b", out), out


def test_python_can_round_trip_between_processes(
    vcan_channel: str,
    socketcan_bus: Callable[..., Any],
    python_peer: Callable[..., Peer],
    hil_timing: HilTiming,
) -> None:
    bus = socketcan_bus(can_filters=sff_filter(0x124))
    import can

    peer = python_peer(ECHO_PEER, vcan_channel, str(hil_timing.timeout(20)), name="echo")
    peer.expect(r"^READY$", seconds=10)
    bus.send(can.Message(arbitration_id=0x123, data=b"\x01\x02\x03", is_extended_id=False))
    reply = bus.recv(timeout=hil_timing.timeout(10))

    assert reply is not None, "no answer from the peer process"
    assert reply.arbitration_id == 0x124
    assert bytes(reply.data) == b"\x03\x02\x01"
    assert reply.channel == vcan_channel
    # SocketCAN stamps received frames with wall-clock (CLOCK_REALTIME) time.
    assert abs(reply.timestamp - time.time()) < hil_timing.timeout(5)
    peer.expect(r"^ECHOED 123#010203$", seconds=5)
    assert peer.wait(seconds=10) == 0


def test_frames_from_other_local_sockets_are_flagged_local(
    socketcan_bus: Callable[..., Any],
) -> None:
    """On vcan every frame comes from this host, so python-can reports ``is_rx=False``.

    The kernel marks locally originated frames (MSG_DONTROUTE) even when they come from
    another socket; drivers must not drop frames with ``is_rx`` False on vcan.
    """
    import can

    rx = socketcan_bus(can_filters=sff_filter(0x125))
    tx = socketcan_bus()
    tx.send(can.Message(arbitration_id=0x125, data=b"\xaa", is_extended_id=False))
    msg = rx.recv(timeout=5.0)
    assert msg is not None
    assert msg.is_rx is False


def test_candump_sees_a_python_can_frame(
    vcan_channel: str,
    can_utils: CanUtils,
    socketcan_bus: Callable[..., Any],
    spawn_peer: SpawnPeer,
    hil_timing: HilTiming,
) -> None:
    import can

    dump = spawn_peer(
        [can_utils.candump, "-L", "-n", "1", f"{vcan_channel},321:7FF"], name="candump"
    )
    bus = socketcan_bus()
    frame = can.Message(arbitration_id=0x321, data=b"\xc0\xff\xee", is_extended_id=False)
    # candump has no "ready" signal: send until it has seen one frame and exited.
    deadline = time.monotonic() + hil_timing.timeout(20)
    while dump.proc.poll() is None and time.monotonic() < deadline:
        bus.send(frame)
        time.sleep(0.1)
    assert dump.wait(seconds=5) == 0, dump.stderr
    match = dump.expect(r"^\((\d+\.\d+)\) (\S+) ([0-9A-F]+)#([0-9A-F]*)$", seconds=5)
    stamp, channel, can_id, data = match.groups()
    assert channel == vcan_channel
    assert int(can_id, 16) == 0x321
    assert data == "C0FFEE"
    assert abs(float(stamp) - time.time()) < hil_timing.timeout(30)


def test_cansend_frame_reaches_python_can(
    vcan_channel: str,
    can_utils: CanUtils,
    socketcan_bus: Callable[..., Any],
    hil_timing: HilTiming,
) -> None:
    bus = socketcan_bus(can_filters=sff_filter(0x322))
    subprocess.run(
        [can_utils.cansend, vcan_channel, "322#0102030405060708"],
        check=True,
        timeout=hil_timing.timeout(10),
    )
    msg = bus.recv(timeout=hil_timing.timeout(10))
    assert msg is not None, "cansend's frame did not arrive"
    assert msg.arbitration_id == 0x322
    assert not msg.is_extended_id
    assert bytes(msg.data) == bytes(range(1, 9))


def test_kernel_receive_filters_drop_other_ids(
    vcan_channel: str,
    socketcan_bus: Callable[..., Any],
    hil_timing: HilTiming,
) -> None:
    import can

    filtered = socketcan_bus(can_filters=sff_filter(0x100))
    # python-can hands the filter to the kernel (CAN_RAW_FILTER), not to a Python loop.
    assert kernel_filters(filtered.socket) == [(0x100, CAN_SFF_MASK | CAN_EFF_FLAG)]

    # A bare kernel socket with the same filter, and a witness that also takes 0x200-0x20F
    # (not everything: on a lab PC other programs may use vcan0 at the same time).
    sff = CAN_SFF_MASK | CAN_EFF_FLAG
    with (
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as only_0x100,
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as witness,
    ):
        only_0x100.setsockopt(
            socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, struct.pack("=II", 0x100, sff)
        )
        witness.setsockopt(
            socket.SOL_CAN_RAW,
            socket.CAN_RAW_FILTER,
            struct.pack("=IIII", 0x100, sff, 0x200, sff & ~0xF),
        )
        only_0x100.bind((vcan_channel,))
        witness.bind((vcan_channel,))

        tx = socketcan_bus()
        for i in range(10):
            tx.send(can.Message(arbitration_id=0x200 + i, data=b"\x00", is_extended_id=False))
        tx.send(can.Message(arbitration_id=0x100, data=b"\x01", is_extended_id=False))

        witness.settimeout(hil_timing.timeout(10))
        seen = [CAN_FRAME.unpack(witness.recv(CAN_FRAME.size))[0] for _ in range(11)]
        assert seen == [*range(0x200, 0x20A), 0x100], "the frames were not all on the bus"

        # 0x100 was sent last and a socket's queue is FIFO: receiving it first proves that
        # none of the ten 0x2xx frames was queued, whatever the timing.
        only_0x100.settimeout(hil_timing.timeout(10))
        can_id, dlc, data = CAN_FRAME.unpack(only_0x100.recv(CAN_FRAME.size))
        assert (can_id, data[:dlc]) == (0x100, b"\x01")
        only_0x100.settimeout(0.05)
        with pytest.raises(TimeoutError):
            only_0x100.recv(CAN_FRAME.size)

    msg = filtered.recv(timeout=hil_timing.timeout(10))
    assert msg is not None
    assert msg.arbitration_id == 0x100
    assert filtered.recv(timeout=0.05) is None


# ZED2 side-by-side YUYV sizes (2K, 1080p, 720p, VGA): both eyes in one frame.
ZED2_SIDE_BY_SIDE = [(4416, 1242), (3840, 1080), (2560, 720), (1344, 376)]


@pytest.mark.parametrize(
    ("width", "height"), ZED2_SIDE_BY_SIDE, ids=[f"{w}x{h}" for w, h in ZED2_SIDE_BY_SIDE]
)
def test_vivid_hdmi_input_takes_zed2_sizes(
    vivid_device: VividDevice, width: int, height: int
) -> None:
    """vivid's HDMI input scales to any size; its webcam input (0) snaps to fixed sizes."""
    vivid_device.select_input(3)
    assert vivid_device.set_format(width, height, "YUYV") == (width, height, "YUYV")


def test_vivid_side_by_side_yuyv_through_opencv(
    vivid_device: VividDevice, hil_timing: HilTiming
) -> None:
    import cv2

    width, height = 2560, 720  # ZED2 side-by-side HD720
    vivid_device.select_input(3)  # HDMI: takes arbitrary sizes
    assert vivid_device.set_format(width, height, "YUYV") == (width, height, "YUYV")

    cap = cv2.VideoCapture(str(vivid_device.path), cv2.CAP_V4L2)
    try:
        assert cap.isOpened(), f"OpenCV cannot open {vivid_device.path}"
        # OpenCV's V4L2 backend sets its own default format on open: ask again.
        assert cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter.fourcc(*"YUYV"))
        assert cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        assert cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        assert cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)
        assert (cap.get(cv2.CAP_PROP_FRAME_WIDTH), cap.get(cv2.CAP_PROP_FRAME_HEIGHT)) == (
            width,
            height,
        )

        stamps_ms = []
        for _ in range(5):
            ok, frame = cap.read()
            assert ok, "OpenCV read no frame"
            # Raw YUYV: two bytes per pixel, not converted to BGR.
            assert frame.shape == (height, width, 2)
            assert frame.dtype == "uint8"
            assert frame.any()
            stamps_ms.append(cap.get(cv2.CAP_PROP_POS_MSEC))
        now_ms = time.monotonic() * 1000.0
    finally:
        cap.release()

    assert all(b > a for a, b in itertools.pairwise(stamps_ms)), stamps_ms
    # V4L2 buffer timestamps are CLOCK_MONOTONIC, unlike SocketCAN's wall clock.
    assert 0.0 <= now_ms - stamps_ms[-1] < hil_timing.timeout(2.0) * 1000.0, (stamps_ms, now_ms)
    assert vivid_device.get_format() == (width, height, "YUYV")
