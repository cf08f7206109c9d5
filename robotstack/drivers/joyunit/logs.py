"""Offline wheel odometry from recorded CAN logs, in every format python-can reads (.log
candump, .asc, .blf, .trc, .csv, .mf4).

Logs are read as streams: memory stays bounded however long the log is. A log taken on a real
vehicle bus carries many other IDs, several channels and frames of odd lengths: only frames of
the chosen channel whose ID (and ID width: 0x123 as an 11-bit and as a 29-bit ID are different
frames) the profile's feedback uses are integrated; everything else is counted by why it was
skipped. A candump line that is not a frame is skipped and counted with its line number; a
stamp that is not a finite time, or a file the format's reader rejects, is an
:class:`InputError` naming the file and the line or frame. Stamps are the log's own (its clock
domain is the trajectory's); the original stamp is kept in each :class:`WheelFeedback` as well.
"""

from __future__ import annotations

import collections
import contextlib
import gc
import io
import logging
import math
import os
import struct
import sys
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import can
import can.io.blf

from robotstack.drivers.joyunit.codec import MalformedFrameError, ProfileCodec, frame_stamp_ns
from robotstack.drivers.joyunit.feedback import WheelFeedback
from robotstack.drivers.joyunit.odometry import OdometryCounters, WheelOdometry
from robotstack.drivers.joyunit.profile import Profile, message_key
from robotstack.errors import InputError
from robotstack.geometry import Pose2D
from robotstack.tum import Trajectory

LOG_SUFFIXES = (".log", ".asc", ".blf", ".trc", ".csv", ".mf4")
#: Stamps beyond this many seconds (year 2255 as Unix time; int64 nanoseconds end at
#: 9.22e9 s) are not a time.
MAX_STAMP_S = 9e9
#: How many line numbers of skipped candump lines are kept for the report.
KEPT_LINE_NUMBERS = 5
#: What the format readers raise on a damaged file.
_READER_ERRORS = (
    ValueError,
    OverflowError,
    OSError,
    EOFError,
    KeyError,
    IndexError,
    struct.error,
    zlib.error,
    can.CanError,
    can.io.blf.BLFParseError,
)


@dataclass
class LogStats:
    """What reading a log did with its frames. ``bad_lines`` counts candump lines that are not a
    frame (``bad_line_numbers`` keeps the first few); ``feedback_channels`` counts the frames of
    the feedback's ID per log channel."""

    frames: int = 0
    used: int = 0
    skipped: collections.Counter[str] = field(default_factory=collections.Counter)
    odometry: OdometryCounters = field(default_factory=OdometryCounters)
    channels: collections.Counter[str] = field(default_factory=collections.Counter)
    feedback_channels: collections.Counter[str] = field(default_factory=collections.Counter)
    bad_lines: int = 0
    bad_line_numbers: list[int] = field(default_factory=list)

    def rejected_share(self) -> float:
        """Share of the used feedback samples that odometry rejected as implausible."""
        return self.odometry.rejected_jumps / self.used if self.used else 0.0


def check_log_path(path: Path) -> None:
    """Raise :class:`InputError` unless ``path`` is an existing log of a readable format."""
    if path.suffix.lower() not in LOG_SUFFIXES:
        raise InputError(
            f"unsupported log format {path.suffix!r} (use {', '.join(LOG_SUFFIXES)})",
            source=str(path),
        )
    if not path.is_file():
        raise InputError("no such file", source=str(path))


def read_log(path: str | Path, stats: LogStats | None = None) -> Iterator[can.Message]:
    """Frames of a CAN log file, streamed; errors name the file and the line or frame."""
    path = Path(path)
    check_log_path(path)
    stats = stats if stats is not None else LogStats()
    if path.suffix.lower() == ".log":
        yield from _read_candump(path, stats)
        return
    with _asammdf_quiet(path):
        yield from _read_with_python_can(path)


def _read_with_python_can(path: Path) -> Iterator[can.Message]:
    """:func:`read_log` of every format but candump: python-can's reader."""
    errors = _reader_errors(path)
    opening: tuple[type[BaseException], ...] = (*errors, ImportError)
    index = 0
    try:
        reader = _open_reader(path)
    except opening as exc:
        failure = InputError(f"cannot read log: {exc}", source=str(path))
        _release_quietly(exc)
        raise failure from None
    with reader:
        frames = iter(reader)
        while True:
            try:
                msg = next(frames)
            except StopIteration:
                return
            except errors as exc:
                raise InputError(
                    f"cannot read log after frame {index}: {exc}", source=str(path)
                ) from exc
            index += 1
            _check_stamp(msg.timestamp, path, f"frame {index}")
            yield msg


@contextlib.contextmanager
def _asammdf_quiet(path: Path) -> Iterator[None]:
    """While a ``.mf4`` is read, asammdf's logger is off: it prints the parse errors of a
    damaged file to stderr, with their tracebacks, before it raises them or skips the block;
    :func:`read_log`'s error names the file instead."""
    logger = logging.getLogger("asammdf")
    previous = logger.disabled
    logger.disabled = previous or path.suffix.lower() == ".mf4"
    try:
        yield
    finally:
        logger.disabled = previous


class _ClampedReads(io.BufferedReader):
    """A binary file whose ``read(n)`` never asks for more than what is left of the file:
    python-can's BLF reader reads the header and object sizes the file states, and Python
    allocates a buffer of the size asked for (a damaged 4-byte size is a 4 GB allocation)."""

    def __init__(self, path: Path) -> None:
        super().__init__(io.FileIO(path, "rb"))
        self._size = os.fstat(self.fileno()).st_size

    def read(self, size: int | None = -1, /) -> bytes:
        if size is not None and size > 0:
            size = max(0, min(size, self._size - self.tell()))
            if size == 0:
                return b""
        return super().read(size)


def _release_quietly(exc: BaseException) -> None:
    """Drop the traceback of a reader that failed to open, so the half-built reader it holds
    is freed now, and keep what its ``__del__`` raises off the user's terminal: asammdf's MDF4
    ``__del__`` of an instance whose ``__init__`` failed raises AttributeError, which Python
    would print as an "Exception ignored" traceback."""
    previous = sys.unraisablehook
    sys.unraisablehook = lambda unraisable: None
    try:
        exc.__traceback__ = None
        exc.__context__ = exc.__cause__ = None
        del exc
        gc.collect()
    finally:
        sys.unraisablehook = previous


def _open_reader(path: Path) -> can.io.generic.MessageReader:
    """python-can's reader of ``path``'s format (BLF over :class:`_ClampedReads`)."""
    if path.suffix.lower() == ".blf":
        return can.BLFReader(_ClampedReads(path))
    return can.LogReader(str(path))


def _reader_errors(path: Path) -> tuple[type[BaseException], ...]:
    """What the reader of ``path``'s format raises on a damaged file: for ``.mf4`` any
    exception, as asammdf's block parsers raise whatever they meet (OverflowError from a seek
    to a damaged address, its zlib backend's own error class from a damaged data block)."""
    if path.suffix.lower() == ".mf4":
        return (Exception,)
    return _READER_ERRORS


def _check_stamp(stamp_s: float, path: Path, where: str) -> None:
    if not (math.isfinite(stamp_s) and abs(stamp_s) < MAX_STAMP_S):
        raise InputError(f"stamp {stamp_s!r} is not a time in seconds", source=f"{path}:{where}")


def _read_candump(path: Path, stats: LogStats) -> Iterator[can.Message]:
    """candump -L lines: ``(stamp) channel ID#DATA`` (``ID##FDATA`` for CAN FD, ``ID#R`` remote,
    an optional ``R``/``T`` direction)."""
    try:
        with path.open("r", encoding="ascii", errors="replace") as handle:
            for number, line in enumerate(_bounded_lines(handle), start=1):
                text = line.strip() if line is not None else None
                if text == "":
                    continue
                msg = _candump_frame(text) if text is not None else None
                if msg is None:
                    stats.bad_lines += 1
                    if len(stats.bad_line_numbers) < KEPT_LINE_NUMBERS:
                        stats.bad_line_numbers.append(number)
                    continue
                _check_stamp(msg.timestamp, path, f"line {number}")
                yield msg
    except OSError as exc:
        raise InputError(f"cannot read log: {exc.strerror}", source=str(path)) from exc


#: The longest candump line read as one (a CAN FD frame with a long channel name is ~300
#: characters); a longer one is not a frame, and is read past in chunks of this size.
MAX_LINE_CHARS = 4096


def _bounded_lines(handle: TextIO) -> Iterator[str | None]:
    """The lines of ``handle``, ``None`` for one longer than :data:`MAX_LINE_CHARS` (read past
    without holding it: a damaged log's tail may be a gigabyte without a newline)."""
    while line := handle.readline(MAX_LINE_CHARS + 1):
        if len(line) <= MAX_LINE_CHARS or line.endswith("\n"):
            yield line
            continue
        while (rest := handle.readline(MAX_LINE_CHARS)) and not rest.endswith("\n"):
            pass
        yield None


_CAN_ERR_FLAG = 0x20000000


def _candump_frame(text: str) -> can.Message | None:
    """One candump line as a frame, or None when it is not one."""
    parts = text.split()
    if len(parts) == 4 and parts[3] in ("R", "T", "r", "t"):
        parts = parts[:3]
    if len(parts) != 3 or not (parts[0].startswith("(") and parts[0].endswith(")")):
        return None
    stamp_text, channel, frame = parts
    can_id_text, sep, data = frame.partition("#")
    if not sep or not 1 <= len(can_id_text) <= 8:
        return None
    try:
        stamp = float(stamp_text[1:-1])
        can_id = int(can_id_text, 16)
        is_fd = data.startswith("#")
        if is_fd:
            data = data[2:]
        if data[:1] in ("R", "r"):
            return can.Message(
                timestamp=stamp,
                arbitration_id=can_id & 0x1FFFFFFF,
                is_extended_id=len(can_id_text) > 3,
                is_remote_frame=True,
                dlc=int(data[1:] or "0"),
                channel=channel,
            )
        payload = bytes.fromhex(data)
    except ValueError:
        return None
    if can_id & _CAN_ERR_FLAG:
        return can.Message(timestamp=stamp, is_error_frame=True, channel=channel)
    return can.Message(
        timestamp=stamp,
        arbitration_id=can_id & 0x1FFFFFFF,
        is_extended_id=len(can_id_text) > 3,
        data=payload,
        is_fd=is_fd,
        channel=channel,
        check=False,
    )


def feedback_from_log(
    path: str | Path, profile: Profile, *, channel: str | None = None, stats: LogStats | None = None
) -> Iterator[WheelFeedback]:
    """Decoded wheel feedback of a log, oldest first, stamped with the log's stamps (ns)."""
    codec = ProfileCodec(profile)
    stats = stats if stats is not None else LogStats()
    feedback_key = message_key(profile.feedback.message)
    profile_keys = profile.all_keys
    last_stamp: int | None = None
    for msg in read_log(path, stats):
        stats.frames += 1
        msg_channel = "-" if msg.channel is None else str(msg.channel)
        stats.channels[msg_channel] += 1
        if msg.is_error_frame:
            stats.skipped["error frame"] += 1
            continue
        key = (msg.arbitration_id, bool(msg.is_extended_id))
        if key != feedback_key:
            stats.skipped["other profile frame" if key in profile_keys else "other ID"] += 1
            continue
        stats.feedback_channels[msg_channel] += 1
        if channel is not None and msg_channel != channel:
            stats.skipped["other channel"] += 1
            continue
        stamp = frame_stamp_ns(msg)
        try:
            decoded = codec.decode(msg, stamp, stamp)
        except MalformedFrameError:
            stats.skipped["malformed"] += 1
            continue
        if not isinstance(decoded, WheelFeedback):
            stats.skipped["other profile frame"] += 1
            continue
        if last_stamp is not None and stamp <= last_stamp:
            stats.skipped["stamp not increasing"] += 1
            continue
        last_stamp = stamp
        stats.used += 1
        yield decoded


@dataclass(frozen=True, slots=True)
class OdometrySample:
    """One integrated feedback sample: the pose (odom→base_link) at ``stamp_ns`` (the log's
    clock, ns), each wheel's distance since the start (m, calibrated radii, forward positive)
    and surface speed (m/s), and whether odometry accepted the sample."""

    stamp_ns: int
    pose: Pose2D
    left_distance_m: float
    right_distance_m: float
    left_speed_m_s: float
    right_speed_m_s: float
    accepted: bool


def odometry_samples(
    path: str | Path,
    profile: Profile,
    *,
    channel: str | None = None,
    stats: LogStats | None = None,
) -> Iterator[OdometrySample]:
    """Integrate a log's feedback sample by sample (streamed)."""
    stats = stats if stats is not None else LogStats()
    odometry = WheelOdometry.from_profile(profile)
    stats.odometry = odometry.counters
    left = right = 0.0
    previous_ns: int | None = None
    for sample in feedback_from_log(path, profile, channel=channel, stats=stats):
        accepted_before = odometry.counters.accepted
        estimate = odometry.update(sample)
        assert estimate.pose is not None
        step = odometry.last_step
        accepted = odometry.counters.accepted > accepted_before
        speeds = (0.0, 0.0)
        if accepted and step is not None and previous_ns is not None:
            left += step[0]
            right += step[1]
            dt_s = (sample.stamp_ns - previous_ns) / 1e9
            speeds = (step[0] / dt_s, step[1] / dt_s)
        previous_ns = sample.stamp_ns
        yield OdometrySample(
            estimate.stamp_ns, estimate.pose, left, right, speeds[0], speeds[1], accepted
        )


def no_feedback_error(path: str | Path, profile: Profile, channel: str | None) -> InputError:
    """The error for a log without a usable feedback frame."""
    return InputError(
        f"no {profile.feedback.message.name} frames of profile {profile.name!r} in the log"
        + (f" on channel {channel!r}" if channel else ""),
        source=str(path),
    )


def odometry_from_log(
    path: str | Path, profile: Profile, *, channel: str | None = None
) -> tuple[Trajectory, LogStats]:
    """The odom→base_link trajectory of a log, and what was skipped (held in memory: for
    long logs stream :func:`odometry_samples` instead)."""
    stats = LogStats()
    stamps: list[int] = []
    poses: list[Pose2D] = []
    for sample in odometry_samples(path, profile, channel=channel, stats=stats):
        stamps.append(sample.stamp_ns)
        poses.append(sample.pose)
    if not stamps:
        raise no_feedback_error(path, profile, channel)
    return Trajectory.from_poses2d(stamps, poses), stats
