"""Recorders of a run beyond the MCAP file: several at once, TUM trajectories, Zenoh publishing.

:class:`FanOutRecorder` hands every record to each of its recorders (MCAP and Zenoh together).
:class:`TumRecorder` writes every localizer's trajectory and the selected one as TUM files.
:class:`ZenohRecorder` publishes through a :class:`~robotstack.runtime.zenoh_bridge.ZenohBridge`
what the bridge has keys for: estimates (odometry under ``odometry``), the map→odom correction
when a selector step changes it, selection steps and diagnostics; the runtime's status snapshots
go out with :meth:`ZenohRecorder.status`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

from robotstack.estimate import ODOM_FRAME, PoseEstimate
from robotstack.geometry import Pose2D
from robotstack.runtime.recorder import NullRecorder, Recorder
from robotstack.runtime.records import (
    DiagnosticRecord,
    EstimateRecord,
    Record,
    SelectionRecord,
    TransformsRecord,
)
from robotstack.runtime.run_status import StatusSnapshot
from robotstack.runtime.zenoh_bridge import ZenohBridge
from robotstack.tum import Trajectory, write_tum

#: File stem of the selected trajectory written by :class:`TumRecorder`.
SELECTED = "selected"


class FanOutRecorder:
    """A :class:`Recorder` that hands every record to each of ``recorders``, in order."""

    def __init__(self, recorders: Sequence[Recorder]) -> None:
        self.recorders = tuple(recorders)

    def attach(self, recorder: Recorder) -> None:
        """Forward to ``recorder`` too, from now on: for a recorder opened only once the run
        that records into this one was built, before it starts."""
        self.recorders = (*self.recorders, recorder)

    def record(self, record: Record) -> None:
        """Hand ``record`` to every recorder, also past one that raises; then raise the first
        failure (a failing Zenoh publisher costs its own records, not the MCAP file's)."""
        failure: Exception | None = None
        for recorder in self.recorders:
            try:
                recorder.record(record)
            except Exception as exc:
                failure = failure or exc
        if failure is not None:
            raise failure

    def close(self) -> None:
        for recorder in self.recorders:
            recorder.close()


def _tum_stem(localizer: str) -> str:
    """The file stem of a localizer's trajectory (a localizer named ``selected`` gets
    ``selected-localizer``: ``selected`` is the selected map's)."""
    return f"{SELECTED}-localizer" if localizer == SELECTED else localizer


class TumRecorder(NullRecorder):
    """A :class:`Recorder` that writes TUM trajectories into ``directory`` when closed:
    ``<source>.tum`` with every OK estimate of each localizer (map localizers in their map
    frame, wheel odometry in ``odom``) and ``selected.tum`` with the selected map's pose at
    each step that selected one (a localizer itself named ``selected`` goes to
    ``selected-localizer.tum``). A repeated or older stamp of a source is skipped (TUM stamps
    increase); empty trajectories are not written."""

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)
        self._tracks: dict[str, tuple[list[int], list[Pose2D]]] = {}
        self._latest: dict[str, PoseEstimate] = {}

    @staticmethod
    def file_names(localizers: Sequence[str]) -> list[str]:
        """The files a run with these localizer names may write (checked before the run)."""
        return [f"{_tum_stem(name)}.tum" for name in localizers] + [f"{SELECTED}.tum"]

    def _add(self, name: str, stamp_ns: int, pose: Pose2D) -> None:
        stamps, poses = self._tracks.setdefault(name, ([], []))
        if stamps and stamp_ns <= stamps[-1]:
            return
        stamps.append(stamp_ns)
        poses.append(pose)

    def record(self, record: Record) -> None:
        if isinstance(record, EstimateRecord):
            estimate = record.estimate
            self._latest[estimate.source] = estimate
            if estimate.ok and estimate.pose is not None:
                self._add(_tum_stem(estimate.source), estimate.stamp_ns, estimate.pose)
        elif isinstance(record, SelectionRecord):
            selected = record.fields.get("selected")
            latest = self._latest.get(selected) if isinstance(selected, str) else None
            if latest is not None and latest.ok and latest.pose is not None:
                self._add(SELECTED, latest.stamp_ns, latest.pose)

    def close(self) -> None:
        """Write the files (atomically, each replacing an older one of the same name)."""
        self.directory.mkdir(parents=True, exist_ok=True)
        for name, (stamps, poses) in self._tracks.items():
            write_tum(self.directory / f"{name}.tum", Trajectory.from_poses2d(stamps, poses))
        self._tracks = {}


class ZenohRecorder(NullRecorder):
    """A :class:`Recorder` publishing over Zenoh (see the module docstring). Of the per-cycle
    transforms only a changed map→odom goes out (odom→base_link goes with each odometry
    estimate); images, per-cycle commands and raw CAN frames stay local (they have no key in
    the key space, and 50 Hz traffic belongs in the MCAP file). ``close`` undeclares the
    bridge; the session is the caller's."""

    def __init__(self, bridge: ZenohBridge) -> None:
        self.bridge = bridge
        self._map_to_odom: tuple[str, int] | None = None  # (map frame, stamp) last published

    def record(self, record: Record) -> None:
        match record:
            case EstimateRecord(estimate=estimate) if estimate.frame == ODOM_FRAME:
                self.bridge.publish_odometry(estimate)
            case EstimateRecord(estimate=estimate):
                self.bridge.publish_estimate(estimate)
            case TransformsRecord(map_to_odom=Pose2D() as correction, map_to_odom_stamp_ns=int()):
                self._publish_map_to_odom(record, correction)
            case SelectionRecord():
                self.bridge.publish_selection(record.stamp_ns, record.fields)
            case DiagnosticRecord():
                self.bridge.publish_diagnostic(record.log_ns, record.text, fault=record.fault)

    def _publish_map_to_odom(self, record: TransformsRecord, correction: Pose2D) -> None:
        assert record.map_to_odom_stamp_ns is not None
        published = (record.map_frame, record.map_to_odom_stamp_ns)
        if published != self._map_to_odom:
            self._map_to_odom = published
            self.bridge.publish_map_to_odom(
                record.map_to_odom_stamp_ns, record.map_frame, correction
            )

    def status(self, snapshot: StatusSnapshot) -> None:
        """Publish a runtime status snapshot under ``status``."""
        record = dataclasses.asdict(snapshot)
        self.bridge.publish_status(int(record.pop("stamp_ns")), record)

    def close(self) -> None:
        self.bridge.close()
