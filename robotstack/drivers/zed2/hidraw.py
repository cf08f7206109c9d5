"""Plain-file access to a hidraw node and to recorded report files, no HID library.

On a hidraw node each ``read`` returns one input report (with its report ID first when the
device numbers its reports, as the ZED sensor MCU does) and feature reports go through the
``HIDIOCSFEATURE``/``HIDIOCGFEATURE`` ioctls (``linux/hidraw.h``). A recording is a file of
fixed-size records, one report each, as :class:`ReportFile` reads it.
"""

from __future__ import annotations

import errno
import fcntl
import os
import select

from robotstack.errors import RobotstackError

#: A read buffer that holds any full-speed HID report (64 bytes) with room to spare.
READ_SIZE = 256


class SensorError(RobotstackError):
    """The sensor interface failed: it could not be opened, went away, or refused a request."""


def _ioc_read_write(nr: int, size: int) -> int:
    """``_IOC(_IOC_READ | _IOC_WRITE, 'H', nr, size)`` of ``linux/ioctl.h`` (x86, arm, riscv)."""
    return (3 << 30) | (size << 16) | (ord("H") << 8) | nr


def hidiocsfeature(size: int) -> int:
    """The ``HIDIOCSFEATURE(size)`` request number."""
    return _ioc_read_write(0x06, size)


def hidiocgfeature(size: int) -> int:
    """The ``HIDIOCGFEATURE(size)`` request number."""
    return _ioc_read_write(0x07, size)


class HidrawDevice:
    """An open ``/dev/hidrawN`` (non-blocking). Errors name the node."""

    def __init__(self, path: str) -> None:
        self.path = path
        try:
            self._fd = os.open(path, os.O_RDWR | os.O_NONBLOCK)
        except OSError as exc:
            raise SensorError(f"{path}: cannot open ({exc.strerror})") from exc

    def fileno(self) -> int:
        return self._fd

    def read_reports(self, max_reports: int) -> list[bytes]:
        """Every report waiting (up to ``max_reports``), without blocking."""
        reports: list[bytes] = []
        while len(reports) < max_reports:
            try:
                data = os.read(self._fd, READ_SIZE)
            except BlockingIOError:
                break
            except OSError as exc:
                raise SensorError(f"{self.path}: read failed ({exc.strerror})") from exc
            if not data:
                raise SensorError(f"{self.path}: device closed")
            reports.append(data)
        return reports

    def wait(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for a report; True when one is waiting."""
        readable, _, failed = select.select([self._fd], [], [self._fd], timeout_s)
        return bool(readable or failed)

    def set_feature(self, report: bytes) -> None:
        """Send a feature report (report ID first)."""
        buffer = bytearray(report)
        try:
            fcntl.ioctl(self._fd, hidiocsfeature(len(buffer)), buffer)
        except OSError as exc:
            raise SensorError(
                f"{self.path}: feature report 0x{report[0]:02x} refused ({exc.strerror})"
            ) from exc

    def get_feature(self, report_id: int, size: int) -> bytes:
        """Read feature report ``report_id`` (``size`` bytes, report ID first)."""
        buffer = bytearray(size)
        buffer[0] = report_id
        try:
            length = fcntl.ioctl(self._fd, hidiocgfeature(size), buffer, True)
        except OSError as exc:
            raise SensorError(
                f"{self.path}: feature report 0x{report_id:02x} unreadable ({exc.strerror})"
            ) from exc
        return bytes(buffer[: max(int(length), 0)])

    def close(self) -> None:
        try:
            os.close(self._fd)
        except OSError as exc:
            if exc.errno != errno.EBADF:
                raise


class ReportFile:
    """A file or pipe of fixed-size report records (``record_size`` bytes each)."""

    def __init__(self, path: str, record_size: int) -> None:
        self.path = path
        self.record_size = record_size
        try:
            self._file = open(path, "rb")  # noqa: SIM115 - held until close()
        except OSError as exc:
            raise SensorError(f"{path}: cannot open ({exc.strerror})") from exc
        self.ended = False

    def read_reports(self, max_reports: int) -> list[bytes]:
        """Up to ``max_reports`` records; a short last record is returned as it is (and will
        be counted as too short by the parser). Sets :attr:`ended` at end of file."""
        data = self._file.read(self.record_size * max_reports)
        if len(data) < self.record_size * max_reports:
            self.ended = True
        size = self.record_size
        return [data[i : i + size] for i in range(0, len(data), size)]

    def close(self) -> None:
        self._file.close()
