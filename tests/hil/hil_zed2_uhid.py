"""A virtual ZED2 sensor MCU on the kernel's user-space HID (``/dev/uhid``), as a HIL peer.

``python hil_zed2_uhid.py UNIQ`` creates a HID device (bus USB, 2b03:f781, ``uniq`` = UNIQ,
a vendor report descriptor with input report 0x01 of 64 bytes and feature reports 0x21 and
0x32), so that the kernel's hid-generic driver gives it a ``/dev/hidrawN`` and
``/sys/class/hidraw`` entry exactly as for the camera. It prints ``READY /dev/hidrawN`` once the
node exists, then answers the stream-status feature report (0x32: set 1/0, read back), counts
keep-alive pings (0x21 0xF2) and, while streaming is on, sends sensor reports paced at 400 Hz
from a generator (0.25 rad/s about z, gravity on z) with its own tick clock. The reports are
encoded with the stack's ``encode_reports``; the parser's tests check that encoder against an
independent ``struct`` layout. Commands, one per stdin line, answered on stdout:

- ``STATS`` → ``STATS <streaming 0/1> <pings> <reports sent>``
- ``STALL 1|0`` → stop / resume sending reports (``OK``)
- ``MALFORMED N`` → send N bad reports, in turn 20 bytes long, with report ID 0x02, and of full
  size but flagged "IMU not valid" (``OK``)
- ``JUMP`` → the tick clock jumps back by 10 s (an MCU restart) (``OK``)
- ``DESTROY`` → remove the device mid-stream (``OK``), then exit.
- ``QUIT`` → destroy and exit.

The ``struct uhid_event`` layout and event numbers are those of ``linux/uhid.h``.
"""

from __future__ import annotations

import os
import select
import struct
import sys
import time
from pathlib import Path

import numpy as np

from robotstack.drivers.zed2.sensor_report import encode_reports

# linux/uhid.h
UHID_DESTROY, UHID_START, UHID_STOP, UHID_OPEN, UHID_CLOSE, UHID_OUTPUT = 1, 2, 3, 4, 5, 6
UHID_GET_REPORT, UHID_GET_REPORT_REPLY, UHID_CREATE2, UHID_INPUT2 = 9, 10, 11, 12
UHID_SET_REPORT, UHID_SET_REPORT_REPLY = 13, 14
UHID_DATA_MAX = 4096
HID_MAX_DESCRIPTOR_SIZE = 4096
#: sizeof(struct uhid_event): type + the largest member (uhid_create2_req).
EVENT_SIZE = 4 + 128 + 64 + 64 + 2 + 2 + 4 * 4 + HID_MAX_DESCRIPTOR_SIZE
BUS_USB = 0x03
EIO = 5

REPORT_BYTES = 64
PERIOD_S = 1 / 400
TICK_S = 1 / 25600

DESCRIPTOR = bytes(
    [
        0x06, 0x00, 0xFF,  # Usage Page (vendor 0xFF00)
        0x09, 0x01,  # Usage (1)
        0xA1, 0x01,  # Collection (Application)
        0x15, 0x00, 0x26, 0xFF, 0x00, 0x75, 0x08,  # Logical 0..255, 8-bit fields
        0x85, 0x01, 0x95, REPORT_BYTES - 1, 0x09, 0x01, 0x81, 0x02,  # Input 0x01, 63 bytes
        0x85, 0x21, 0x95, 0x01, 0x09, 0x02, 0xB1, 0x02,  # Feature 0x21, 1 byte (commands)
        0x85, 0x32, 0x95, 0x01, 0x09, 0x03, 0xB1, 0x02,  # Feature 0x32, 1 byte (stream)
        0xC0,  # End Collection
    ]
)  # fmt: skip


def _event(kind: int, payload: bytes) -> bytes:
    return (struct.pack("<I", kind) + payload).ljust(EVENT_SIZE, b"\0")


def create2(uniq: str) -> bytes:
    payload = struct.pack(
        "<128s64s64sHHIIII",
        b"ZED 2 sensors (uhid)", b"robotstack-hil", uniq.encode(),
        len(DESCRIPTOR), BUS_USB, 0x2B03, 0xF781, 0x0309, 0,
    ) + DESCRIPTOR  # fmt: skip
    return _event(UHID_CREATE2, payload)


def input2(report: bytes) -> bytes:
    return _event(UHID_INPUT2, struct.pack("<H", len(report)) + report)


def find_hidraw(uniq: str) -> str | None:
    for node in sorted(Path("/sys/class/hidraw").glob("hidraw*")):
        try:
            uevent = (node / "device" / "uevent").read_text()
        except OSError:
            continue
        if f"HID_UNIQ={uniq}" in uevent.splitlines():
            return f"/dev/{node.name}"
    return None


class VirtualMcu:
    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.streaming = False
        self.stalled = False
        self.pings = 0
        self.sent = 0
        self.tick = 1_000_000
        self.next_s = time.monotonic()

    def handle(self, event: bytes) -> None:
        kind = struct.unpack_from("<I", event)[0]
        if kind == UHID_GET_REPORT:
            req_id, rnum, _rtype = struct.unpack_from("<IBB", event, 4)
            if rnum == 0x32:
                data = bytes([0x32, int(self.streaming)])
                reply = struct.pack("<IHH", req_id, 0, len(data)) + data
            else:
                reply = struct.pack("<IHH", req_id, EIO, 0)
            os.write(self.fd, _event(UHID_GET_REPORT_REPLY, reply))
        elif kind == UHID_SET_REPORT:
            req_id, rnum, _rtype, size = struct.unpack_from("<IBBH", event, 4)
            data = event[12 : 12 + size]
            err = 0
            if rnum == 0x32 and len(data) >= 2:
                self.streaming = data[1] == 1
                self.next_s = time.monotonic()
            elif rnum == 0x21 and len(data) >= 2 and data[1] == 0xF2:
                self.pings += 1
            else:
                err = EIO
            os.write(self.fd, _event(UHID_SET_REPORT_REPLY, struct.pack("<IH", req_id, err)))

    def stream(self) -> None:
        """Send the reports due since the last call (a burst after a slow moment)."""
        if not self.streaming or self.stalled:
            self.next_s = time.monotonic()
            return
        due = int((time.monotonic() - self.next_s) / PERIOD_S)
        if due <= 0:
            return
        due = min(due, 40)
        self.next_s += due * PERIOD_S
        ticks = self.tick + 64 * np.arange(1, due + 1)
        self.tick = int(ticks[-1])
        times_ns = (ticks * 78125) // 2
        gyro = np.tile([0.0, 0.0, 0.25], (due, 1))
        accel = np.tile([0.0, 0.0, 9.81], (due, 1))
        for report in encode_reports(times_ns, gyro, accel, pad_to=REPORT_BYTES):
            os.write(self.fd, input2(report))
        self.sent += due

    def malformed(self, n: int) -> None:
        for i in range(n):
            good = encode_reports(
                np.array([(self.tick + 1) * 78125 // 2]), np.zeros((1, 3)), np.zeros((1, 3)),
                pad_to=REPORT_BYTES,
            )[0]  # fmt: skip
            kind = i % 3
            if kind == 0:
                bad = good[:20]
            elif kind == 1:
                bad = bytes([0x02]) + good[1:]
            else:
                bad = good[:1] + b"\x01" + good[2:]
            os.write(self.fd, input2(bad))


def main(uniq: str) -> None:
    fd = os.open("/dev/uhid", os.O_RDWR | os.O_CLOEXEC)
    os.write(fd, create2(uniq))
    mcu = VirtualMcu(fd)
    node = None
    deadline = time.monotonic() + 60
    while node is None and time.monotonic() < deadline:
        readable, _, _ = select.select([fd], [], [], 0.05)
        if readable:
            mcu.handle(os.read(fd, EVENT_SIZE))
        node = find_hidraw(uniq)
    if node is None:
        print("ERROR no hidraw node appeared", flush=True)
        sys.exit(1)
    print(f"READY {node}", flush=True)
    stdin = sys.stdin.fileno()
    buffer = b""
    try:
        while True:
            readable, _, _ = select.select([fd, stdin], [], [], PERIOD_S)
            if fd in readable:
                mcu.handle(os.read(fd, EVENT_SIZE))
            if stdin in readable:
                chunk = os.read(stdin, 4096)
                if not chunk:
                    return
                buffer += chunk
                while b"\n" in buffer:
                    line, buffer = buffer.split(b"\n", 1)
                    words = line.decode().split()
                    if not words:
                        continue
                    if words[0] == "STATS":
                        print(f"STATS {int(mcu.streaming)} {mcu.pings} {mcu.sent}", flush=True)
                    elif words[0] == "STALL":
                        mcu.stalled = words[1] == "1"
                        print("OK", flush=True)
                    elif words[0] == "MALFORMED":
                        mcu.malformed(int(words[1]))
                        print("OK", flush=True)
                    elif words[0] == "JUMP":
                        mcu.tick -= 10 * 25600
                        print("OK", flush=True)
                    elif words[0] in ("DESTROY", "QUIT"):
                        os.write(fd, _event(UHID_DESTROY, b""))
                        print("OK", flush=True)
                        return
            mcu.stream()
    finally:
        os.close(fd)


if __name__ == "__main__":
    main(sys.argv[1])
