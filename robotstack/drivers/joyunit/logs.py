"""Offline wheel odometry from recorded CAN logs (python-can formats: .log candump, .asc, .blf).

A log taken on a real vehicle bus carries many other IDs, several channels and frames of odd
lengths: only frames of the chosen channel whose ID the profile's feedback uses are integrated;
everything else is counted by why it was skipped. Stamps are the log's own (its clock domain is
the trajectory's); the original stamp is kept in each :class:`WheelFeedback` as well.
"""

from __future__ import annotations

import collections
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can

from robotstack.drivers.joyunit.codec import MalformedFrameError, ProfileCodec, frame_stamp_ns
from robotstack.drivers.joyunit.feedback import WheelFeedback
from robotstack.drivers.joyunit.odometry import OdometryCounters, WheelOdometry
from robotstack.drivers.joyunit.profile import Profile
from robotstack.errors import InputError
from robotstack.geometry import Pose2D
from robotstack.tum import Trajectory

LOG_SUFFIXES = (".log", ".asc", ".blf")


@dataclass
class LogStats:
    """What reading a log did with its frames."""

    frames: int = 0
    used: int = 0
    skipped: collections.Counter[str] = field(default_factory=collections.Counter)
    odometry: OdometryCounters = field(default_factory=OdometryCounters)
    channels: collections.Counter[str] = field(default_factory=collections.Counter)


def read_log(path: str | Path) -> Iterator[can.Message]:
    """Frames of a python-can log file; errors name the file."""
    path = Path(path)
    if path.suffix.lower() not in LOG_SUFFIXES:
        raise InputError(
            f"unsupported log format {path.suffix!r} (use {', '.join(LOG_SUFFIXES)})",
            source=str(path),
        )
    if not path.is_file():
        raise InputError("no such file", source=str(path))
    try:
        yield from can.LogReader(str(path))
    except (ValueError, OSError, can.CanError) as exc:
        raise InputError(f"cannot read log: {exc}", source=str(path)) from exc


def feedback_from_log(
    path: str | Path, profile: Profile, *, channel: str | None = None, stats: LogStats | None = None
) -> Iterator[WheelFeedback]:
    """Decoded wheel feedback of a log, oldest first, stamped with the log's stamps (ns)."""
    codec = ProfileCodec(profile)
    stats = stats if stats is not None else LogStats()
    feedback_id = profile.feedback.message.frame_id
    last_stamp: int | None = None
    for msg in read_log(path):
        stats.frames += 1
        msg_channel = None if msg.channel is None else str(msg.channel)
        stats.channels[msg_channel or "-"] += 1
        if channel is not None and msg_channel != channel:
            stats.skipped["other channel"] += 1
            continue
        if msg.is_error_frame:
            stats.skipped["error frame"] += 1
            continue
        if msg.arbitration_id != feedback_id:
            reason = "other profile frame" if msg.arbitration_id in profile.all_ids else "other ID"
            stats.skipped[reason] += 1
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


def odometry_from_log(
    path: str | Path, profile: Profile, *, channel: str | None = None
) -> tuple[Trajectory, LogStats]:
    """The odom→base_link trajectory of a log, and what was skipped."""
    stats = LogStats()
    odometry = WheelOdometry(
        profile.geometry, max_wheel_speed_m_s=profile.limits.max_wheel_speed_m_s
    )
    stamps: list[int] = []
    poses: list[Pose2D] = []
    for sample in feedback_from_log(path, profile, channel=channel, stats=stats):
        estimate = odometry.update(sample)
        assert estimate.pose is not None
        stamps.append(estimate.stamp_ns)
        poses.append(estimate.pose)
    stats.odometry = odometry.counters
    if not stamps:
        raise InputError(
            f"no {profile.feedback.message.name} frames of profile {profile.name!r} in the log"
            + (f" on channel {channel!r}" if channel else ""),
            source=str(path),
        )
    return Trajectory.from_poses2d(stamps, poses), stats
