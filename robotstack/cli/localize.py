"""``robotstack localize``: localize a stereo stream in one or more visual maps.

The front end runs once per frame and every map's localizer consumes its features (the
localization pipeline). Outputs in ``--out``: ``NAME.tum`` per map (the frames it localized,
stamped from the source: KITTI ``times.txt`` seconds when present) and ``status.csv`` (every
frame, every map: status, inlier count, error); ``--record FILE.mcap`` adds an MCAP recording
(docs/recording.md).
"""

from __future__ import annotations

import csv
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import click
import numpy as np
from numpy.typing import NDArray
from rich.console import Console
from rich.table import Table

from robotstack.cli.recording_options import open_recorder, recording_options
from robotstack.cli.select import (
    parse_map_option,
    select_trajectories,
    summary_tables,
    write_outputs,
)
from robotstack.clock import MonotonicClock, ns_to_seconds
from robotstack.errors import InputError
from robotstack.estimate import PoseEstimate
from robotstack.geometry import matrices_to_quaternions, yaw_to_quaternion
from robotstack.localizer_contract import STEREO_FRAME, LocalizerContext, LocalizerSpec
from robotstack.localizers.visual.plugin import PLUGIN_NAME
from robotstack.plugins import PluginManager
from robotstack.runtime.pipeline import LocalizationPipeline
from robotstack.runtime.recorder import NullRecorder, Recorder
from robotstack.selection.params import SelectorParams
from robotstack.selection.steps import StepPolicy
from robotstack.sources import open_source
from robotstack.tum import Trajectory, read_tum, write_tum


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


def parse_frames(text: str | None) -> slice:
    """``START:STOP:STEP`` (any part may be empty) → a slice of frame indices."""
    if text is None:
        return slice(None)
    parts = text.split(":")
    if len(parts) > 3:
        raise click.BadParameter(f"expected START:STOP:STEP, got {text!r}", param_hint="--frames")
    try:
        values = [int(p) if p.strip() else None for p in parts]
    except ValueError:
        raise click.BadParameter(f"not integers: {text!r}", param_hint="--frames") from None
    if len(values) == 3 and values[2] is not None and values[2] <= 0:
        raise click.BadParameter("STEP must be positive", param_hint="--frames")
    return slice(*values)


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
    recorder: Recorder | None = None,
) -> dict[str, MapTrack]:
    """Run every map's localizer over the source's frames; returns each map's track.
    ``recorder`` gets every localized frame's image and calibration, every map's estimate
    (pose and status) and a diagnostic for each front-end failure."""
    recorder = recorder if recorder is not None else NullRecorder()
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
    handle = status_csv.open("w", newline="", encoding="utf-8") if status_csv else None
    try:
        if handle is not None:
            writer = csv.writer(handle)
            writer.writerow(["stamp_s", "sequence", "map", "status", "inliers", "error"])
        index = -1
        while (frame := source.read()) is not None:
            index += 1
            if not wanted(index, frames):
                continue
            # with wheel odometry in the raw inputs, the selector would consume these estimates
            errors_before = sum(d.errors for d in pipeline.derivers.values())
            estimates = pipeline.process(frame.stamp_ns, {STEREO_FRAME: frame})
            if sum(d.errors for d in pipeline.derivers.values()) > errors_before:
                failed = "; ".join(d.last_error or "" for d in pipeline.derivers.values())
                recorder.diagnostic(frame.stamp_ns, f"front end failed: {failed}", fault=False)
                estimates = {
                    name: PoseEstimate.lost(frame.stamp_ns, name, name, f"front end: {failed}")
                    for name in maps
                }
            recorder.image(frame)
            for name, estimate in estimates.items():
                recorder.estimate(estimate)
                inner = pipeline.localizers[name].inner
                T_map_base = getattr(inner, "T_map_base", None) if estimate.ok else None
                tracks[name].add(estimate, T_map_base)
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


@click.command("localize")
@click.option("--map", "map_options", multiple=True, required=True, help="NAME=FILE, repeatable.")
@click.option("--source", "source_spec", required=True, help="Stereo source, e.g. kitti:DIR.")
@click.option(
    "--out",
    "out_dir",
    required=True,
    type=click.Path(file_okay=False, path_type=Path),
    help="Output folder (NAME.tum per map, status.csv).",
)
@click.option("--frames", "frames_text", default=None, help="Frame slice START:STOP:STEP.")
@click.option("--features", type=click.IntRange(100, 10000), default=None, help="ORB features.")
@click.option(
    "--odom",
    "odom_path",
    type=click.Path(dir_okay=False, exists=True, path_type=Path),
    default=None,
    help="Wheel odometry (TUM): also run the selector, write selected.tum and trace.csv.",
)
@click.option(
    "--window",
    type=click.IntRange(min=1),
    default=100,
    show_default=True,
    help="Selector window w (steps) with --odom.",
)
@recording_options("left images (decimated), calibration, every map's pose and status")
def localize(
    *,
    map_options: tuple[str, ...],
    source_spec: str,
    out_dir: Path,
    frames_text: str | None,
    features: int | None,
    odom_path: Path | None,
    window: int,
    record: Path | None,
    foxglove: bool,
    foxglove_host: str,
    foxglove_port: int,
) -> None:
    """Localize a stereo stream in every --map; write NAME.tum per map."""
    maps = parse_map_option(map_options)
    frames = parse_frames(frames_text)
    out_dir.mkdir(parents=True, exist_ok=True)
    resources: dict[str, object] = {}
    if features is not None:
        resources["visual_frontend"] = {"n_features": features}
    recorder = open_recorder(
        record, foxglove=foxglove, host=foxglove_host, port=foxglove_port, console=Console()
    )
    try:
        tracks = localize_stream(
            source_spec,
            maps,
            frames=frames,
            resources=resources,
            status_csv=out_dir / "status.csv",
            recorder=recorder,
        )
    finally:
        if recorder is not None:
            recorder.close()
    table = Table(title=f"localization of {source_spec}")
    for column in ("map", "frames", "localized", "failure ratio", "mean inliers", "file"):
        table.add_column(column)
    for name, track in tracks.items():
        path = out_dir / f"{name}.tum"
        write_tum(path, track.trajectory())
        ok = len(track.stamps_ns)
        ratio = 1.0 - ok / track.tries if track.tries else float("nan")
        mean_inliers = float(np.mean(track.inliers)) if track.inliers else float("nan")
        table.add_row(
            name, str(track.tries), str(ok), f"{ratio:.1%}", f"{mean_inliers:.0f}", str(path)
        )
    Console().print(table)
    if odom_path is not None:
        _select(tracks, odom_path, window, out_dir)


def _select(tracks: Mapping[str, MapTrack], odom_path: Path, window: int, out_dir: Path) -> None:
    """The selector over this run: one step per frame any map localized. A map that was LOST
    at a frame has no pose stamped there, and its previous one is older than the step's max age
    (half the frame period), so it counts as missing at that step."""
    trajectories = {name: track.trajectory() for name, track in tracks.items()}
    stamps = sorted({int(s) for t in trajectories.values() for s in t.stamps_ns})
    if len(stamps) < 2:
        raise InputError("too few localized frames to run the selector", source=str(odom_path))
    half_period_s = float(np.median(np.diff(stamps))) / 2e9
    params = SelectorParams(window=window, max_age_s=half_period_s)
    run = select_trajectories(
        trajectories, read_tum(odom_path), params, stamps=stamps, policy=StepPolicy.INTERPOLATE
    )
    write_outputs(out_dir, run, None)
    for table in summary_tables(run, params):
        Console().print(table)
