"""``robotstack odometry``: a recorded CAN log of any profile → TUM odometry trajectory."""

from __future__ import annotations

from pathlib import Path

import click
from rich.console import Console

from robotstack.drivers.joyunit.logs import odometry_from_log
from robotstack.drivers.joyunit.profile import DEFAULT_PROFILE, load_profile
from robotstack.tum import write_tum


@click.command()
@click.option("--profile", default=DEFAULT_PROFILE, show_default=True, help="Name or TOML path.")
@click.option("--interface", default=None, help="Accepted for symmetry; logs need no bus.")
@click.option("--channel", default=None, help="Accepted for symmetry; see --log-channel.")
@click.option("--bitrate", type=int, default=None, help="Accepted for symmetry.")
@click.option(
    "--log",
    "log_file",
    required=True,
    type=click.Path(dir_okay=False, path_type=Path),
    help="CAN log (.log candump, .asc, .blf).",
)
@click.option("--out", required=True, type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--log-channel",
    default=None,
    help="Use only frames of this log channel: a name in candump logs (can0), a number in "
    "ASC/BLF logs (0-based, as python-can reads them).",
)
def odometry(
    *,
    profile: str,
    interface: str | None,
    channel: str | None,
    bitrate: int | None,
    log_file: Path,
    out: Path,
    log_channel: str | None,
) -> None:
    """Integrate the wheel feedback of a CAN log into a TUM trajectory (frame odom)."""
    del interface, channel, bitrate  # offline: the bus options do not apply
    prof = load_profile(profile)
    trajectory, stats = odometry_from_log(log_file, prof, channel=log_channel)
    write_tum(out, trajectory)
    console = Console(stderr=True)
    skipped = ", ".join(f"{k} {v}" for k, v in sorted(stats.skipped.items())) or "none"
    last = trajectory.poses2d()[-1]
    console.print(
        f"{len(trajectory)} poses to {out} from {stats.used} of {stats.frames} frames; "
        f"skipped: {skipped}; odometry rejected jumps {stats.odometry.rejected_jumps}, "
        f"gaps {stats.odometry.rejected_gaps}; end x {last.x:+.3f} m y {last.y:+.3f} m "
        f"yaw {last.yaw:+.3f} rad"
    )
