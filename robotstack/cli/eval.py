"""``robotstack eval``: an estimated trajectory against ground truth (paper 001's metrics).

Inputs are TUM or KITTI pose files (told apart by their column count, or ``--kitti`` for the
ground truth). KITTI camera poses become base_link poses of a forward-looking camera (x forward,
z up), the convention of maps built from KITTI folders; they are stamped from ``times.txt``
beside the file, or ``--times``, or at 10 Hz from 0 s like the KITTI source.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import click
from rich.console import Console
from rich.table import Table

from robotstack.cli.localize import parse_frames
from robotstack.evaluation import (
    ErrorStats,
    EvaluationResult,
    evaluate,
    read_trajectory,
)
from robotstack.jsondata import json_safe
from robotstack.kitti import read_kitti_poses
from robotstack.localizers.visual.model import default_camera_mount
from robotstack.tum import Trajectory


def _fmt(stats: ErrorStats, scale: float = 1.0) -> list[str]:
    if stats.count == 0:
        return ["-"] * 3
    return [
        f"{stats.max * scale:.3f}",
        f"{stats.mean * scale:.3f} ± {stats.std * scale:.3f}",
        f"{stats.rmse * scale:.3f}",
    ]


def result_tables(result: EvaluationResult) -> list[Table]:
    """Rich tables of an evaluation: accuracy per alignment, then failures."""
    accuracy = Table(title="accuracy (matched poses)")
    accuracy.add_column("alignment")
    accuracy.add_column("error")
    for column in ("max", "mean ± SD", "RMSE"):
        accuracy.add_column(column, justify="right")
    deg = 180.0 / math.pi
    for acc in result.accuracy:
        accuracy.add_row(acc.alignment, "position 3D \\[m]", *_fmt(acc.position_3d_m))
        accuracy.add_row("", "position planar \\[m]", *_fmt(acc.position_planar_m))
        accuracy.add_row("", "rotation \\[deg]", *_fmt(acc.rotation_rad, deg))
        accuracy.add_row("", "yaw \\[deg]", *_fmt(acc.yaw_rad, deg))
    failures = Table(title="failures")
    for column in (
        "tries",
        "localized",
        "failure ratio",
        "failure time max \\[s]",
        "mean ± SD \\[s]",
    ):
        failures.add_column(column, justify="right")
    times = result.failure_time_s
    failures.add_row(
        str(result.tries),
        str(result.localized),
        f"{result.failure_ratio:.1%}",
        "-" if times.count == 0 else f"{times.max:.2f}",
        "-" if times.count == 0 else f"{times.mean:.2f} ± {times.std:.2f}",
    )
    return [accuracy, failures]


def result_json(result: EvaluationResult) -> dict[str, object]:
    """The evaluation as plain JSON-able data."""

    def stats(s: ErrorStats) -> dict[str, float | int]:
        return {"count": s.count, "max": s.max, "mean": s.mean, "std": s.std, "rmse": s.rmse}

    return {
        "tries": result.tries,
        "localized": result.localized,
        "failure_ratio": result.failure_ratio,
        "failure_time_s": stats(result.failure_time_s),
        "accuracy": {
            a.alignment: {
                "position_3d_m": stats(a.position_3d_m),
                "position_planar_m": stats(a.position_planar_m),
                "rotation_rad": stats(a.rotation_rad),
                "yaw_rad": stats(a.yaw_rad),
            }
            for a in result.accuracy
        },
    }


@click.command("eval")
@click.option("--gt", "gt_path", required=True, type=click.Path(dir_okay=False, path_type=Path))
@click.option("--est", "est_path", required=True, type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--align",
    is_flag=True,
    help="Also report errors after SE(3), SE(2) and Sim(3) (with scale) alignment.",
)
@click.option("--kitti", is_flag=True, help="The ground truth is a KITTI pose file.")
@click.option(
    "--times",
    "times_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="times.txt for a KITTI ground truth (default: beside it).",
)
@click.option(
    "--max-dt",
    "max_dt_s",
    type=float,
    default=0.02,
    show_default=True,
    help="Largest stamp difference (s) of an estimate answering a ground-truth pose.",
)
@click.option(
    "--frames",
    "frames_text",
    default=None,
    help="Only these ground-truth poses (the tries), START:STOP:STEP as in localize.",
)
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of tables.")
def eval_command(
    *,
    gt_path: Path,
    est_path: Path,
    align: bool,
    kitti: bool,
    times_path: Path | None,
    max_dt_s: float,
    frames_text: str | None,
    as_json: bool,
) -> None:
    """Errors (max, mean ± SD, RMSE), failure ratio and failure time of EST against GT.

    \b
    Examples:
      robotstack eval --gt gt.tum --est out/map1.tum --align
      robotstack eval --gt DIR/poses.txt --est out/kitti.tum --kitti --json
    """
    mount = default_camera_mount(0.0)
    if kitti or times_path is not None:
        gt = read_kitti_poses(gt_path, times_path=times_path, camera_mount=mount)
    else:
        gt = read_trajectory(gt_path, camera_mount=mount)
    est = read_trajectory(est_path, camera_mount=mount)
    if frames_text is not None:
        keep = parse_frames(frames_text)
        gt = Trajectory(gt.stamps_ns[keep], gt.rows[keep])
    alignments = ("none", "se3", "se2", "sim3") if align else ("none",)
    result = evaluate(gt, est, max_dt_ns=round(max_dt_s * 1e9), alignments=alignments)
    if as_json:
        click.echo(json.dumps(json_safe(result_json(result)), indent=2, allow_nan=False))
        return
    console = Console()
    for table in result_tables(result):
        console.print(table)
