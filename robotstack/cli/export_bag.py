"""``robotstack export-bag``: a run's TUM trajectories as a ROS 2 bag (``rosbags``, optional)."""

from __future__ import annotations

from pathlib import Path

import click
from rich.console import Console

from robotstack.cli.select import parse_map_option
from robotstack.estimate import ODOM_FRAME
from robotstack.runtime.rosbag_export import STORAGES
from robotstack.runtime.rosbag_export import export_bag as write_bag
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
@click.option("--map-frame", default="map", show_default=True, help="Frame of the pose files.")
@click.option(
    "--odom-frame",
    default=ODOM_FRAME,
    show_default=True,
    help="Frame of the odometry (the stack's, as on a recording's /tf).",
)
@click.option(
    "--storage",
    type=click.Choice(STORAGES),
    default="sqlite3",
    show_default=True,
    help="Bag storage: rosbag2's SQLite 3 database or one MCAP file.",
)
def export_bag(
    *,
    out: Path,
    odometry: Path | None,
    pose_options: tuple[str, ...],
    selected: Path | None,
    map_frame: str,
    odom_frame: str,
    storage: str,
) -> None:
    """Write OUT (a new ROS 2 bag folder): /odom, /tf, /localizer/NAME/pose (docs/recording.md).

    \b
    Example:
      robotstack export-bag cond1-bag --storage mcap \\
        --odometry demo-out/cond1/odometry.tum \\
        --selected demo-out/cond1/selected.tum --pose map1=demo-out/cond1/map1.tum
    """
    poses = {name: read_tum(path) for name, path in parse_map_option(pose_options).items()}
    counts = write_bag(
        out,
        odometry=read_tum(odometry) if odometry is not None else None,
        poses=poses,
        selected=read_tum(selected) if selected is not None else None,
        map_frame=map_frame,
        odom_frame=odom_frame,
        storage=storage,
    )
    summary = ", ".join(f"{topic} {count}" for topic, count in counts.items())
    Console().print(f"wrote {out}: {summary}")
