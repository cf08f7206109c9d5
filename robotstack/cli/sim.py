"""``robotstack sim``: the simulated world: list it, render a preview, record datasets."""

from __future__ import annotations

import shutil
from pathlib import Path

import click
import cv2
import numpy as np
from rich.console import Console
from rich.progress import Progress, TaskID
from rich.table import Table

from robotstack.cli.demo import cache_option, default_cache_dir, mapper_option
from robotstack.errors import InputError
from robotstack.geometry import Pose2D


@click.group()
def sim() -> None:
    """Simulated office world with four environmental conditions (paper 000, Section III).

    \b
    Example:
      robotstack sim info
    """


@sim.command()
@click.option("--world", default="office", show_default=True, help="Built-in name or .toml path.")
def info(world: str) -> None:
    """List the world's conditions and routes.

    \b
    Example:
      robotstack sim info --world office
    """
    from robotstack.sim.world import load_world

    loaded = load_world(world)
    console = Console()
    console.print(f"[bold]{loaded.name}[/bold]: {loaded.description} ({loaded.source})")
    console.print(
        f"{loaded.size_m[0]:g} m x {loaded.size_m[1]:g} m x {loaded.height_m:g} m, "
        f"{len(loaded.surfaces)} surfaces, {len(loaded.lamps)} lamps, seed {loaded.seed}"
    )
    table = Table(title="conditions")
    for column in ("id", "name", "time of day", "blinds", "description"):
        table.add_column(column)
    for c in loaded.conditions:
        table.add_row(str(c.id), c.name, c.time_of_day, c.blinds, c.description)
    console.print(table)
    routes = Table(title="routes")
    for column in ("name", "length (m)", "closed", "corner radius (m)"):
        routes.add_column(column)
    for route in loaded.routes.values():
        routes.add_row(
            route.name, f"{route.length_m:.1f}", str(route.closed), f"{route.corner_radius_m:g}"
        )
    console.print(routes)


@sim.command()
@click.option("--world", default="office", show_default=True, help="Built-in name or .toml path.")
@click.option("--condition", default="1", show_default=True, help="Condition id or name.")
@click.option("--route", default="loop", show_default=True, help="Route for --at.")
@click.option("--at", "at_m", type=float, default=None, help="Arc length (m) along the route.")
@click.option("--pose", nargs=3, type=float, default=None, help="X Y YAW (m, m, rad), world.")
@click.option("--resolution", default="VGA", show_default=True, help="VGA or HD720.")
@click.option("--all-conditions", is_flag=True, help="One row per condition.")
@click.argument("out", type=click.Path(dir_okay=False, path_type=Path))
def render(
    *,
    world: str,
    condition: str,
    route: str,
    at_m: float | None,
    pose: tuple[float, float, float] | None,
    resolution: str,
    all_conditions: bool,
    out: Path,
) -> None:
    """Write a preview PNG (left | right) at a pose (default: the route start).

    \b
    Example:
      robotstack sim render --at 30 --all-conditions preview.png
    """
    from robotstack.sim.renderer import StereoRenderer
    from robotstack.sim.world import load_world

    loaded = load_world(world)
    where = Pose2D(*pose) if pose is not None else loaded.route(route).pose_at(at_m or 0.0)
    renderer = StereoRenderer(loaded, resolution=resolution)
    conditions = loaded.conditions if all_conditions else (loaded.condition(condition),)
    rows = []
    for c in conditions:
        view = renderer.render_view(where, c)
        rows.append(np.hstack([view.left, view.right]))
    if not cv2.imwrite(str(out), np.vstack(rows)):
        raise InputError("cannot write image", source=str(out))
    click.echo(f"{out}: pose x={where.x:.2f} y={where.y:.2f} yaw={where.yaw:.3f}")


@sim.command()
@click.option("--world", default="office", show_default=True, help="Built-in name or .toml path.")
@click.option("--condition", default="1", show_default=True, help="Condition id or name.")
@click.option("--route", default="loop", show_default=True)
@click.option("--resolution", default="VGA", show_default=True, help="VGA or HD720.")
@click.option("--fps", type=float, default=15.0, show_default=True, help="Frames per second.")
@click.option("--speed", type=float, default=0.5, show_default=True, help="Driving speed (m/s).")
@click.option("--laps", type=float, default=1.0, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True, help="Camera and drive noise.")
@click.option("--profile", default="joyunit-x", show_default=True, help="Joy Unit CAN profile.")
@click.option("--ideal-drive", is_flag=True, help="No wheel slip, radius error or encoder noise.")
@click.option("--max-frames", type=int, default=None, help="Stop after this many frames.")
@click.argument("out", type=click.Path(file_okay=False, path_type=Path))
def record(
    *,
    world: str,
    condition: str,
    route: str,
    resolution: str,
    fps: float,
    speed: float,
    laps: float,
    seed: int,
    profile: str,
    ideal_drive: bool,
    max_frames: int | None,
    out: Path,
) -> None:
    """Drive the simulated chair round ROUTE over (virtual) CAN and record a dataset to OUT.

    \b
    Example:
      robotstack sim record --condition 2 --route loop office-cond2
    """
    from robotstack.runtime.sim_record import RecordSettings
    from robotstack.runtime.sim_record import record as run_record

    settings = RecordSettings(
        world=world,
        condition=condition,
        route=route,
        resolution=resolution,
        fps=fps,
        speed_m_s=speed,
        laps=laps,
        seed=seed,
        profile=profile,
        drive_noise=not ideal_drive,
        max_frames=max_frames,
    )
    with Progress(transient=True) as bar:
        task = bar.add_task("recording", total=None)

        def progress(done: int, total: int) -> None:
            bar.update(task, completed=done, total=total)

        summary = run_record(out, settings, progress=progress)
    click.echo(
        f"{summary.path}: {summary.frames} frames, {summary.duration_s:.1f} s, "
        f"{summary.distance_m:.1f} m driven, {summary.can_frames} CAN frames, "
        f"odometry end-point error {summary.odometry_end_error_m:.3f} m "
        f"({100 * summary.odometry_end_error_m / max(summary.distance_m, 1e-9):.2f} %)"
    )


@sim.command()
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path(".cache/maps"),
    show_default=True,
    help="Folder for sim-<world>-cond<c>.map (configs/sim.toml reads ../.cache/maps).",
)
@click.option("--route", default="loop", show_default=True, help="Route the maps cover.")
@click.option("--resolution", default="VGA", show_default=True, help="VGA or HD720.")
@mapper_option
@cache_option
def maps(
    *, out_dir: Path, route: str, resolution: str, mapper: str, cache_dir: Path | None
) -> None:
    """Build (or reuse the demo's cached) maps 1-4 of ROUTE under conditions 1-4, aligned to
    map 1, and write them where a robot TOML can name them (configs/sim.toml).

    \b
    Example:
      robotstack sim maps --route loop --out .cache/maps
    """
    from robotstack.runtime.demo.maps import align_maps, build_or_load
    from robotstack.runtime.demo.settings import full

    settings = full().replace(route_name=route, resolution=resolution.upper(), mapper=mapper)
    cache = cache_dir or default_cache_dir()
    built: dict[str, Path] = {}
    with Progress(transient=True) as bar:
        for condition_id in settings.conditions:
            task = bar.add_task(f"map {condition_id}", total=None)

            def progress(done: int, total: int, task: TaskID = task) -> None:
                bar.update(task, completed=done, total=total)

            built[f"map{condition_id}"], _ = build_or_load(
                settings, condition_id, cache, progress=progress
            )
    out_dir.mkdir(parents=True, exist_ok=True)
    for name, (path, figures) in align_maps(settings, built, cache).items():
        target = out_dir / f"sim-{settings.world}-cond{name.removeprefix('map')}.map"
        shutil.copyfile(path, target)
        click.echo(f"{target}: {name}, {figures['alignment']} to {figures['aligned_to']}")
