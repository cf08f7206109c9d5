"""``robotstack demo``: the main job end to end in the simulator (docs/demo.md)."""

from __future__ import annotations

import os
from pathlib import Path

import click
from rich.console import Console

from robotstack.errors import InputError


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/robotstack/demo-maps`` (``~/.cache/...`` when unset)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "robotstack" / "demo-maps"


#: ``--cache DIR``: the demo's map cache (``demo`` and ``sim maps`` share it).
cache_option = click.option(
    "--cache",
    "cache_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Map cache folder [default: $XDG_CACHE_HOME/robotstack/demo-maps].",
)
#: ``--mapper``: how the demo's maps are built (docs/demo.md).
mapper_option = click.option(
    "--mapper",
    type=click.Choice(["slam", "posed"]),
    default="slam",
    show_default=True,
    help="slam: the stereo mapper on the mapping drives + alignment; posed: maps at the "
    "simulator's true poses (a reference).",
)


@click.command()
@click.option("--quick", is_flag=True, help="The ~14 m quick route (about 2 CPU-minutes in all).")
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("demo-out"),
    show_default=True,
    help="Folder for report.json, figures, TUM files, traces and logs.",
)
@click.option(
    "--record",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Record each drive to MCAP (one file per condition: NAME-cond<c>.mcap); an existing "
    "file is refused unless --force and kept when the drive fails.",
)
@click.option("--force", is_flag=True, help="Replace existing --record files.")
@click.option("--workers", type=int, default=2, show_default=True, help="Worker processes.")
@cache_option
@click.option("--route", default=None, help="Drive another route of the world (e.g. loop).")
@click.option(
    "--conditions",
    default="1,2,3,4",
    show_default=True,
    help="Running conditions to drive (maps 1-4 are always built under conditions 1-4).",
)
@click.option("--resolution", default="VGA", show_default=True, help="VGA or HD720.")
@mapper_option
@click.option("--camera-hz", type=float, default=None, help="Localization steps per second.")
@click.option("--window", type=int, default=None, help="Selector window w (steps).")
@click.option(
    "--inject-gaps",
    is_flag=True,
    help="Seeded LOST stretches (0.5-2 s, per map and of every map at once) and late frames "
    "in the map localizers' output, between the localizers and the selector.",
)
@click.option(
    "--selector-on-empty",
    type=click.Choice(["reinit", "restart", "hold"]),
    default="reinit",
    show_default=True,
    help="What the selector does when every compared valid map goes missing (docs/selection.md).",
)
@click.option(
    "--removal-factor",
    type=float,
    default=1.0,
    show_default=True,
    help="Algorithm 1 removes a map only if its v exceeds the other's v times this (>= 1).",
)
@click.option(
    "--removal-margin",
    type=float,
    default=0.0,
    show_default=True,
    help="... and the other's v plus this margin (>= 0, v's unit).",
)
@click.option(
    "--odometry",
    type=click.Choice(["wheel", "wheel-gyro"]),
    default="wheel",
    show_default=True,
    help="The selector's interoceptive source: wheel odometry, or wheel odometry with the "
    "heading from the simulated IMU's gyroscope (wheel-gyro-odometry).",
)
@click.option(
    "--realtime",
    is_flag=True,
    help="Drive through the runtime's threads on the real clock, frames at the camera rate "
    "(one drive after the other); default: stepped on a manual clock, deterministic.",
)
@click.option(
    "--realtime-priority",
    type=click.IntRange(1, 99),
    default=None,
    help="With --realtime: SCHED_FIFO priority of the control thread (root/CAP_SYS_NICE).",
)
def demo(
    *,
    quick: bool,
    out_dir: Path,
    record: Path | None,
    force: bool,
    workers: int,
    cache_dir: Path | None,
    route: str | None,
    conditions: str,
    resolution: str,
    mapper: str,
    camera_hz: float | None,
    window: int | None,
    inject_gaps: bool,
    selector_on_empty: str,
    removal_factor: float,
    removal_margin: float,
    odometry: str,
    realtime: bool,
    realtime_priority: int | None,
) -> None:
    """Build (or reuse) maps 1-4 under conditions 1-4, then drive the route closed-loop under
    each condition with all four maps, the interoceptive source (--odometry, wheel
    odometry by default) and the map selector (paper 000, Section III), on the Joy Unit
    simulator over virtual CAN. Prints Table II; writes report.json; exits 1 when a goal is not
    met.

    \b
    Examples:
      robotstack demo --quick
      robotstack demo --quick --out run1 --record run1/run.mcap
      robotstack demo --quick --odometry wheel-gyro
    """
    from robotstack.cli.outputs import check_outputs
    from robotstack.runtime.demo.report import goal_lines, unmet_goals
    from robotstack.runtime.demo.runner import record_paths, run_demo
    from robotstack.runtime.demo.settings import full
    from robotstack.runtime.demo.settings import quick as quick_settings

    if workers < 1:
        raise InputError(f"must be >= 1, got {workers}", field="--workers")
    if realtime_priority is not None and not realtime:
        raise InputError("needs --realtime", field="--realtime-priority")
    try:
        ids = tuple(int(c) for c in conditions.split(",") if c.strip())
    except ValueError:
        raise InputError(
            f"not a list of condition ids: {conditions!r}", field="--conditions"
        ) from None
    settings = quick_settings() if quick else full()
    changes: dict[str, object] = {
        "drives": ids,
        "resolution": resolution.upper(),
        "mapper": mapper,
        "inject_gaps": inject_gaps,
        "selector_on_empty": selector_on_empty,
        "removal_factor": removal_factor,
        "removal_margin": removal_margin,
        "odometry": odometry,
    }
    if route is not None:
        changes["route_name"] = route
    if camera_hz is not None:
        changes["camera_hz"] = camera_hz
    if window is not None:
        changes["window"] = window
    settings = settings.replace(**changes)
    recordings = record_paths(record, settings.driven)
    check_outputs({f"--record (cond {c})": path for c, path in recordings.items()}, force=force)
    console = Console()
    report = run_demo(
        settings,
        out_dir=out_dir,
        cache_dir=cache_dir or default_cache_dir(),
        workers=workers,
        record=record,
        force=force,
        console=console,
        realtime=realtime,
        realtime_priority=realtime_priority,
    )
    timing = report["timing"]
    console.print(
        f"maps {timing['maps_s']:.1f} s, drives {timing['drives_s']:.1f} s, "
        f"total {timing['total_s']:.1f} s; report: {out_dir / 'report.json'}"
    )
    for line in goal_lines(report):
        console.print(line)
    unmet = unmet_goals(report)
    if unmet:
        console.print(f"[red]goals not met:[/red] {', '.join(unmet)}")
        click.get_current_context().exit(1)
