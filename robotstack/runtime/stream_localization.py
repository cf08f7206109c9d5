"""One run of the localization pipeline over a recorded stereo stream: every frame through the
front end once and every visual map's localizer, each map's localized poses kept as a track
(``robotstack localize`` writes them as TUM files).
"""

from __future__ import annotations

import csv
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from robotstack.clock import Clock, MonotonicClock, ns_to_seconds
from robotstack.estimate import PoseEstimate
from robotstack.geometry import matrices_to_quaternions, yaw_to_quaternion
from robotstack.localizer_contract import STEREO_FRAME, LocalizerContext, LocalizerSpec
from robotstack.localizers.visual.plugin import PLUGIN_NAME
from robotstack.plugins import PluginManager
from robotstack.runtime.pipeline import LocalizationPipeline
from robotstack.runtime.recorder import NullRecorder, Recorder
from robotstack.runtime.records import DiagnosticRecord, EstimateRecord, ImageRecord
from robotstack.sources import open_source
from robotstack.tum import Trajectory


@dataclass
class MapTrack:
    """What one map's localizer produced over a run."""

    stamps_ns: list[int] = field(default_factory=list)
    rows: list[NDArray[np.float64]] = field(default_factory=list)
    tries: int = 0
    inliers: list[float] = field(default_factory=list)

    def add(self, estimate: PoseEstimate, T_map_base: NDArray[np.float64] | None) -> None:
        """Record one estimate; OK ones become a TUM row (3D when the localizer has it)."""
        self.tries += 1
        if not estimate.ok or estimate.pose is None:
            return
        if T_map_base is not None:
            quat = matrices_to_quaternions(T_map_base[None, :3, :3])[0]
            row = np.r_[T_map_base[:3, 3], quat]
        else:
            pose = estimate.pose
            row = np.array([pose.x, pose.y, 0.0, *yaw_to_quaternion(pose.yaw)])
        self.stamps_ns.append(estimate.stamp_ns)
        self.rows.append(row)
        self.inliers.append(estimate.quality or 0.0)

    def trajectory(self) -> Trajectory:
        """The localized poses."""
        rows = np.array(self.rows, dtype=np.float64).reshape(-1, 7)
        return Trajectory(np.array(self.stamps_ns, dtype=np.int64), rows)


def wanted(index: int, frames: slice) -> bool:
    """Whether frame ``index`` (from 0) falls in the slice (non-negative bounds)."""
    start = frames.start or 0
    step = frames.step or 1
    return (
        index >= start
        and (frames.stop is None or index < frames.stop)
        and ((index - start) % step == 0)
    )


def localize_stream(
    source_spec: str,
    maps: Mapping[str, Path],
    *,
    frames: slice = slice(None),
    resources: Mapping[str, object] | None = None,
    status_csv: Path | None = None,
    start_recording: Callable[[Clock], Recorder] | None = None,
) -> dict[str, MapTrack]:
    """Run every map's localizer over the source's frames; returns each map's track.
    ``start_recording`` is called with the run's clock once the maps and the source are open (so
    a run that cannot start records nothing); its recorder gets every localized frame's image
    and calibration, every map's estimate (pose and status) and a diagnostic for each front-end
    failure."""
    clock = MonotonicClock()
    context = LocalizerContext(clock=clock, resources=dict(resources or {}))
    specs = [
        LocalizerSpec(name=name, plugin=PLUGIN_NAME, options={"map": str(path)}, source="--map")
        for name, path in maps.items()
    ]
    pipeline = LocalizationPipeline(manager=PluginManager(), specs=specs, context=context)
    tracks = {name: MapTrack() for name in maps}
    source = open_source(source_spec, clock=clock)
    writer = None
    handle = None
    try:
        recorder = start_recording(clock) if start_recording is not None else NullRecorder()
        handle = status_csv.open("w", newline="", encoding="utf-8") if status_csv else None
        if handle is not None:
            writer = csv.writer(handle)
            writer.writerow(["stamp_s", "sequence", "map", "status", "inliers", "error"])
        index = -1
        while (frame := source.read()) is not None:
            index += 1
            if not wanted(index, frames):
                continue
            # with wheel odometry in the raw inputs, the selector would consume these estimates
            estimates = pipeline.process(frame.stamp_ns, {STEREO_FRAME: frame})
            now_ns = clock.now_ns()
            if pipeline.failed_inputs:
                failed = "; ".join(pipeline.failed_inputs.values())
                recorder.record(
                    DiagnosticRecord(now_ns, f"front end failed: {failed}", fault=False)
                )
            recorder.record(ImageRecord(now_ns, frame))
            for name, estimate in estimates.items():
                recorder.record(EstimateRecord(now_ns, estimate))
                tracks[name].add(estimate, pipeline.localizers[name].T_map_base)
                if writer is not None:
                    writer.writerow(
                        [
                            f"{ns_to_seconds(frame.stamp_ns):.9f}",
                            frame.sequence,
                            name,
                            estimate.status.value,
                            "" if estimate.quality is None else f"{estimate.quality:g}",
                            estimate.error or "",
                        ]
                    )
    finally:
        source.close()
        if handle is not None:
            handle.close()
    return tracks
