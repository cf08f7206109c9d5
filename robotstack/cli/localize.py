"""``robotstack localize``: localize a stereo stream in one or more visual maps.

The front end runs once per frame and every map's localizer consumes its features (the
localization pipeline). Outputs in ``--out``: ``NAME.tum`` per map (the frames it localized,
stamped from the source: KITTI ``times.txt`` seconds when present) and ``status.csv`` (every
frame, every map: status, inlier count, error); ``--record FILE.mcap`` adds an MCAP recording
(docs/recording.md).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import click
import numpy as np
from rich.console import Console
from rich.table import Table

from robotstack.cli.outputs import atomic_outputs, check_outputs
from robotstack.cli.recording_options import recording_options, staged_recording
from robotstack.cli.select import (
    output_paths,
    output_writers,
    parse_map_option,
    select_trajectories,
    summary_tables,
)
from robotstack.errors import InputError
from robotstack.outputs import Writer
from robotstack.runtime.stream_localization import MapTrack, localize_stream
from robotstack.selection.params import SelectorParams
from robotstack.selection.steps import StepPolicy
from robotstack.tum import Trajectory, read_tum, write_tum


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
@click.option("--force", is_flag=True, help="Replace existing outputs (in --out, --record).")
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
    force: bool,
) -> None:
    """Localize a stereo stream in every --map; write NAME.tum per map.

    The outputs in --out (existing ones only with --force) appear together when the run
    succeeded; a failed run leaves the folder as it was.

    \b
    Examples:
      robotstack localize --map A=a.map --map B=b.map --source kitti:DIR --out OUT
      robotstack localize --map A=a.map --source kitti:DIR --out OUT --odom odom.tum
    """
    maps = parse_map_option(map_options)
    frames = parse_frames(frames_text)
    odometry = read_tum(odom_path) if odom_path is not None else None
    tums = {name: out_dir / f"{name}.tum" for name in maps}
    selector_paths = output_paths(out_dir) if odometry is not None else []
    status_path = out_dir / "status.csv"
    paths = [status_path, *tums.values(), *selector_paths]
    options = {f"--out ({path.name})": path for path in paths}
    check_outputs(options, force=force)
    resources: dict[str, object] = {}
    if features is not None:
        resources["visual_frontend"] = {"n_features": features}
    with (
        staged_recording(
            record, foxglove=foxglove, host=foxglove_host, port=foxglove_port, force=force
        ) as recording,
        atomic_outputs(options, force=force) as by_option,
    ):
        staged = list(by_option.values())
        tracks = localize_stream(
            source_spec,
            maps,
            frames=frames,
            resources=resources,
            status_csv=staged[0],
            start_recording=lambda clock: recording.start(clock, Console()),
        )
        table = Table(title=f"localization of {source_spec}")
        for column in ("map", "frames", "localized", "failure ratio", "mean inliers", "file"):
            table.add_column(column)
        tum_staged = staged[1 : 1 + len(tums)]
        for (name, track), temporary in zip(tracks.items(), tum_staged, strict=True):
            write_tum(temporary, track.trajectory())
            ok = len(track.stamps_ns)
            ratio = 1.0 - ok / track.tries if track.tries else float("nan")
            mean_inliers = float(np.mean(track.inliers)) if track.inliers else float("nan")
            table.add_row(
                name,
                str(track.tries),
                str(ok),
                f"{ratio:.1%}",
                f"{mean_inliers:.0f}",
                str(tums[name]),
            )
        Console().print(table)
        if odometry is not None:
            writers = _select(tracks, odometry, window, out_dir, source=str(odom_path))
            selector_staged = staged[1 + len(tums) :]
            for write, temporary in zip(writers.values(), selector_staged, strict=True):
                write(temporary)


def _select(
    tracks: Mapping[str, MapTrack], odometry: Trajectory, window: int, out_dir: Path, *, source: str
) -> dict[Path, Writer]:
    """The selector over this run: one step per frame any map localized. A map that was LOST
    at a frame has no pose stamped there, and its previous one is older than the step's max age
    (half the frame period), so it counts as missing at that step."""
    trajectories = {name: track.trajectory() for name, track in tracks.items()}
    stamps = sorted({int(s) for t in trajectories.values() for s in t.stamps_ns})
    if len(stamps) < 2:
        raise InputError("too few localized frames to run the selector", source=source)
    half_period_s = float(np.median(np.diff(stamps))) / 2e9
    params = SelectorParams(window=window, max_age_s=half_period_s)
    run = select_trajectories(
        trajectories, odometry, params, stamps=stamps, policy=StepPolicy.INTERPOLATE
    )
    for table in summary_tables(run, params):
        Console().print(table)
    return output_writers(out_dir, run, None)
