"""Recorders of a run beyond the MCAP file: several at once, and Zenoh publishing.

:class:`FanOutRecorder` hands every record to each of its recorders (MCAP and Zenoh together).
:class:`ZenohRecorder` publishes through a :class:`~robotstack.runtime.zenoh_bridge.ZenohBridge`
what the bridge has keys for: estimates (odometry under ``odometry``), selection steps and
diagnostics; the runtime's status snapshots go out with :meth:`ZenohRecorder.status`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

from robotstack.drivers.zed2.frames import StereoFrame
from robotstack.estimate import ODOM_FRAME, PoseEstimate
from robotstack.geometry import Pose2D
from robotstack.runtime.navigation import StatusSnapshot
from robotstack.runtime.recorder import Recorder
from robotstack.runtime.zenoh_bridge import ZenohBridge


class FanOutRecorder:
    """A :class:`Recorder` that forwards every call to each of ``recorders``, in order."""

    def __init__(self, recorders: Sequence[Recorder]) -> None:
        self.recorders = tuple(recorders)

    def estimate(self, estimate: PoseEstimate) -> None:
        for recorder in self.recorders:
            recorder.estimate(estimate)

    def transforms(
        self, stamp_ns: int, map_frame: str, map_to_odom: Pose2D | None, odom_to_base: Pose2D
    ) -> None:
        for recorder in self.recorders:
            recorder.transforms(stamp_ns, map_frame, map_to_odom, odom_to_base)

    def selection(self, stamp_ns: int, record: Mapping[str, Any]) -> None:
        for recorder in self.recorders:
            recorder.selection(stamp_ns, record)

    def image(self, frame: StereoFrame) -> None:
        for recorder in self.recorders:
            recorder.image(frame)

    def command(
        self, stamp_ns: int, commanded: tuple[float, float], smoothed: tuple[float, float]
    ) -> None:
        for recorder in self.recorders:
            recorder.command(stamp_ns, commanded, smoothed)

    def can_frame(
        self,
        stamp_ns: int,
        arbitration_id: int,
        data: bytes,
        *,
        is_extended: bool,
        is_error: bool,
        original_stamp_ns: int | None = None,
        received: bool = True,
    ) -> None:
        for recorder in self.recorders:
            recorder.can_frame(
                stamp_ns,
                arbitration_id,
                data,
                is_extended=is_extended,
                is_error=is_error,
                original_stamp_ns=original_stamp_ns,
                received=received,
            )

    def diagnostic(self, stamp_ns: int, text: str, *, fault: bool) -> None:
        for recorder in self.recorders:
            recorder.diagnostic(stamp_ns, text, fault=fault)

    def close(self) -> None:
        for recorder in self.recorders:
            recorder.close()


class ZenohRecorder:
    """A :class:`Recorder` publishing over Zenoh (see the module docstring). Transforms, images,
    per-cycle commands and raw CAN frames stay local (they have no key in the key space, and
    50 Hz traffic belongs in the MCAP file). ``close`` undeclares the bridge; the session is
    the caller's."""

    def __init__(self, bridge: ZenohBridge) -> None:
        self.bridge = bridge

    def estimate(self, estimate: PoseEstimate) -> None:
        if estimate.frame == ODOM_FRAME:
            self.bridge.publish_odometry(estimate)
        else:
            self.bridge.publish_estimate(estimate)

    def transforms(
        self, stamp_ns: int, map_frame: str, map_to_odom: Pose2D | None, odom_to_base: Pose2D
    ) -> None:
        """Not published."""

    def selection(self, stamp_ns: int, record: Mapping[str, Any]) -> None:
        self.bridge.publish_selection(stamp_ns, record)

    def image(self, frame: StereoFrame) -> None:
        """Not published."""

    def command(
        self, stamp_ns: int, commanded: tuple[float, float], smoothed: tuple[float, float]
    ) -> None:
        """Not published (the status carries the speeds)."""

    def can_frame(
        self,
        stamp_ns: int,
        arbitration_id: int,
        data: bytes,
        *,
        is_extended: bool,
        is_error: bool,
        original_stamp_ns: int | None = None,
        received: bool = True,
    ) -> None:
        """Not published."""

    def diagnostic(self, stamp_ns: int, text: str, *, fault: bool) -> None:
        self.bridge.publish_diagnostic(stamp_ns, text, fault=fault)

    def status(self, snapshot: StatusSnapshot) -> None:
        """Publish a runtime status snapshot under ``status``."""
        record = dataclasses.asdict(snapshot)
        self.bridge.publish_status(int(record.pop("stamp_ns")), record)

    def close(self) -> None:
        self.bridge.close()
