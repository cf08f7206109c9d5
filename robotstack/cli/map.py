"""``robotstack map``: build visual sparse maps, align them to a reference, summarise them.

- ``map build --source SOURCE --out FILE``: run the front end and the mapper over a stereo
  source (``kitti:DIR``, ``sim:office?condition=1&route=loop``, ``video:...``, ``zed2:...``) and
  save the map (:mod:`robotstack.localizers.visual.mapfile` format).
- ``map align --reference A.map B.map ...``: register each map to the reference
  (:mod:`robotstack.localizers.visual.align`), print the residuals, write the aligned maps.
- ``map info FILE``: keyframes, points, reference line length, file size, condition, alignment.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path

import click
import numpy as np
from numpy.typing import NDArray
from rich.console import Console
from rich.table import Table

from robotstack.cli.localize import parse_frames, wanted
from robotstack.clock import MonotonicClock
from robotstack.errors import InputError, RobotstackError
from robotstack.geometry import Pose2D
from robotstack.localizers.visual.align import AlignmentConfig, align_map, apply_alignment
from robotstack.localizers.visual.frontend import FrontEnd, FrontEndConfig
from robotstack.localizers.visual.geometry3d import rotation_angle
from robotstack.localizers.visual.mapfile import load_map, map_summary, save_map
from robotstack.localizers.visual.mapping import TrackResult, build_map
from robotstack.localizers.visual.model import StereoFeatures
from robotstack.runtime.robot_config import CameraMount
from robotstack.sources import open_source
from robotstack.tum import read_tum


def _floats(text: str, count: int, option: str) -> list[float]:
    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise click.BadParameter(f"not numbers: {text!r}", param_hint=option) from None
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise click.BadParameter(
            f"expected {count} finite numbers, got {text!r}", param_hint=option
        )
    return values


def camera_mount(source: object, mount: str | None) -> NDArray[np.float64]:
    """``T_base_cam``: from ``--mount`` when given, else the source's own mount when it knows
    one (the simulator does), else the camera at base_link (KITTI and other datasets)."""
    if mount:
        return CameraMount(*_floats(mount, 6, "--mount")).T_base_cam()
    own = getattr(source, "T_base_cam", None)
    if isinstance(own, np.ndarray) and own.shape == (4, 4):
        return np.asarray(own, dtype=np.float64)
    return CameraMount().T_base_cam()


@click.group(name="map")
def map_group() -> None:
    """Build, align and inspect visual sparse maps."""


@map_group.command()
@click.option("--source", "source_spec", required=True, help="Stereo source spec.")
@click.option("--out", "out_path", required=True, type=click.Path(path_type=Path))
@click.option("--condition", default="", help="Condition label stored in the map.")
@click.option(
    "--odometry",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Wheel odometry (TUM, odom→base_link, stamped like the source) as motion prior.",
)
@click.option("--start-pose", help="x,y,yaw (m, m, rad) of the first keyframe's base_link.")
@click.option(
    "--mount",
    help="Camera mount x,y,z,roll,pitch,yaw (m, rad) in base_link (default: the source's own "
    "mount, else all zero).",
)
@click.option("--frames", "frames_text", help="START:STOP:STEP of the source's frames.")
@click.option("--features", type=int, default=None, help="ORB features per frame.")
def build(
    *,
    source_spec: str,
    out_path: Path,
    condition: str,
    odometry: Path | None,
    start_pose: str | None,
    mount: str | None,
    frames_text: str | None,
    features: int | None,
) -> None:
    """Build a map from a stereo source and save it."""
    start = Pose2D(*_floats(start_pose, 3, "--start-pose")) if start_pose else None
    frames = parse_frames(frames_text)
    front_end = FrontEnd(FrontEndConfig(n_features=features) if features else None)
    trajectory = read_tum(odometry) if odometry else None
    console = Console(stderr=True)
    source = open_source(source_spec, clock=MonotonicClock())
    T_base_cam = camera_mount(source, mount)
    counts = {"frames": 0, "keyframes": 0}

    def stream() -> Iterator[StereoFeatures]:
        index = -1
        while (frame := source.read()) is not None:
            index += 1
            if wanted(index, frames):
                yield front_end.extract(frame)

    def progress(result: TrackResult) -> None:
        counts["frames"] += 1
        counts["keyframes"] += int(result.keyframe)
        if counts["frames"] % 25 == 0:
            console.print(
                f"frame {result.sequence}: {counts['keyframes']} keyframes inserted, "
                f"{result.n_inliers} inliers"
            )

    try:
        visual_map = build_map(
            stream(),
            calibration=source.calibration,
            T_base_cam=T_base_cam,
            condition=condition,
            start_pose=start,
            odometry=trajectory,
            on_frame=progress,
        )
    finally:
        source.close()
    out_path.parent.mkdir(parents=True, exist_ok=True)
    save_map(visual_map, out_path)
    summary = map_summary(visual_map)
    click.echo(
        f"{out_path}: {counts['frames']} frames, {summary['keyframes']} keyframes, "
        f"{summary['map_points']} points, route {float(summary['route_length_m']):.1f} m, "  # type: ignore[arg-type]
        f"{out_path.stat().st_size / 1e6:.2f} MB"
    )


@map_group.command()
@click.option(
    "--reference",
    "reference_path",
    required=True,
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
)
@click.argument(
    "maps", nargs=-1, required=True, type=click.Path(exists=True, dir_okay=False, path_type=Path)
)
@click.option(
    "--out-dir",
    type=click.Path(file_okay=False, path_type=Path),
    help="Where the aligned maps go (same names); default: NAME.aligned.map beside each input.",
)
@click.option("--model", type=click.Choice(["se3", "planar"]), default="se3", show_default=True)
@click.option("--json", "as_json", is_flag=True, help="Print machine-readable JSON.")
def align(
    reference_path: Path, maps: tuple[Path, ...], out_dir: Path | None, model: str, as_json: bool
) -> None:
    """Align maps to a reference map (relocalized keyframes + robust rigid fit)."""
    reference = load_map(reference_path)
    label = reference.condition or reference_path.stem
    config = AlignmentConfig(model=model)
    rows: list[dict[str, object]] = []
    failures: list[str] = []
    for path in maps:
        if path.resolve() == reference_path.resolve():
            raise InputError("is the reference itself", source=str(path))
        visual_map = load_map(path)
        try:
            result = align_map(visual_map, reference, config=config, source=str(path))
        except RobotstackError as exc:
            failures.append(str(exc))
            rows.append({"map": str(path), "error": str(exc)})
            continue
        target = (out_dir / path.name) if out_dir else path.with_suffix(".aligned.map")
        target.parent.mkdir(parents=True, exist_ok=True)
        save_map(apply_alignment(visual_map, result.T_align, label), target)
        rows.append(
            {
                "map": str(path),
                "out": str(target),
                "keyframes": result.n_keyframes,
                "relocalized": result.n_relocalized,
                "inliers": result.n_inliers,
                "inlier_ratio": result.inlier_ratio,
                "rms_m": result.rms_m,
                "max_m": result.max_m,
                "rotation_rms_deg": math.degrees(result.rotation_rms_rad),
                "translation_m": result.translation_m,
                "rotation_deg": math.degrees(result.rotation_rad),
                "T_align": result.T_align.tolist(),
            }
        )
    if as_json:
        click.echo(json.dumps({"reference": str(reference_path), "maps": rows}, indent=2))
    else:
        table = Table(title=f"alignment to {reference_path} ({model})")
        columns = ("map", "reloc.", "inliers", "RMS m", "max m", "rot. RMS °", "|t| m", "angle °")
        for column in columns:
            table.add_column(column)
        for row in rows:
            if "error" in row:
                table.add_row(str(row["map"]), "[red]refused[/red]", "", "", "", "", "", "")
                continue
            table.add_row(
                str(row["map"]),
                f"{row['relocalized']}/{row['keyframes']}",
                f"{row['inliers']} ({float(row['inlier_ratio']):.0%})",  # type: ignore[arg-type]
                f"{row['rms_m']:.3f}",
                f"{row['max_m']:.3f}",
                f"{row['rotation_rms_deg']:.2f}",
                f"{row['translation_m']:.3f}",
                f"{row['rotation_deg']:.2f}",
            )
        Console().print(table)
    if failures:
        raise RobotstackError("; ".join(failures))


@map_group.command()
@click.argument("path", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print machine-readable JSON.")
def info(path: Path, as_json: bool) -> None:
    """Summarise a map file."""
    visual_map = load_map(path)
    summary = map_summary(visual_map)
    size = path.stat().st_size
    length = float(summary["route_length_m"])  # type: ignore[arg-type]
    summary["file_size_bytes"] = size
    summary["mb_per_100_m"] = size / 1e6 / length * 100.0 if length > 0 else None
    summary["T_align_translation_m"] = float(np.linalg.norm(visual_map.T_align[:3, 3]))
    summary["T_align_rotation_deg"] = math.degrees(rotation_angle(visual_map.T_align[:3, :3]))
    if as_json:
        click.echo(json.dumps(summary, indent=2))
        return
    table = Table(title=str(path), show_header=False)
    table.add_column("field")
    table.add_column("value")
    for key, value in summary.items():
        text = f"{value:.3f}" if isinstance(value, float) else str(value)
        table.add_row(key, text)
    Console().print(table)
