"""``robotstack export-bag``: a run's TUM trajectories as a ROS 2 bag (``rosbags``, optional)."""

from __future__ import annotations

from pathlib import Path

import click
from rich.console import Console

from robotstack.cli.select import parse_map_option
from robotstack.tum import read_tum

TUM_FILE = click.Path(exists=True, dir_okay=False, path_type=Path)


@click.command("export-bag")
@click.argument("out", type=click.Path(file_okay=False, path_type=Path))
@click.option("--odometry", type=TUM_FILE, default=None, help="Wheel odometry, TUM (odom frame).")
@click.option(
    "--pose",
    "pose_options",
    multiple=True,
    metavar="NAME=FILE",
    help="A localizer's trajectory, TUM (map frame); repeatable.",
)
@click.option(
    "--selected",
    type=TUM_FILE,
    default=None,
    help="The selected trajectory (selected.tum): also map->odom on /tf (needs --odometry).",
)
@click.option("--map-frame", default="map", show_default=True)
def export_bag(
    *,
    out: Path,
    odometry: Path | None,
    pose_options: tuple[str, ...],
    selected: Path | None,
    map_frame: str,
) -> None:
    """Write OUT (a new ROS 2 bag folder): /odom, /tf, /localizer/NAME/pose (docs/recording.md)."""
    from robotstack.runtime.rosbag_export import export_bag as write_bag

    poses = {name: read_tum(path) for name, path in parse_map_option(pose_options).items()}
    counts = write_bag(
        out,
        odometry=read_tum(odometry) if odometry is not None else None,
        poses=poses,
        selected=read_tum(selected) if selected is not None else None,
        map_frame=map_frame,
    )
    summary = ", ".join(f"{topic} {count}" for topic, count in counts.items())
    Console().print(f"wrote {out}: {summary}")
