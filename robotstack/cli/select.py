"""``robotstack select``: run the multi-map selector offline on TUM trajectories."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import click
import numpy as np
from numpy.typing import NDArray
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from robotstack.clock import ns_to_seconds
from robotstack.config import load_layered
from robotstack.errors import InputError
from robotstack.estimate import ODOM_FRAME
from robotstack.outputs import Writer, check_outputs, write_outputs
from robotstack.selection import EmptySetPolicy, MapSelector, SelectorParams, write_trace_csv
from robotstack.selection.offline import OfflineRun, run_offline
from robotstack.selection.plot import plot_fig4
from robotstack.selection.report import format_stats, step_errors, table_ii
from robotstack.selection.steps import EstimateBuffer, StepPolicy, form_steps
from robotstack.selection.trace import error_columns
from robotstack.tum import Trajectory, read_tum, write_tum


def parse_map_option(values: tuple[str, ...]) -> dict[str, Path]:
    """``NAME=FILE`` pairs in the order given; names must be unique and non-empty."""
    maps: dict[str, Path] = {}
    for value in values:
        name, sep, path = value.partition("=")
        name = name.strip()
        if not sep or not name or not path:
            raise click.BadParameter(f"expected NAME=FILE, got {value!r}", param_hint="--map")
        if name in maps:
            raise click.BadParameter(f"map {name!r} given twice", param_hint="--map")
        maps[name] = Path(path)
    return maps


#: Most steps one ``select`` run forms (about 2.8 h of odometry at 20 Hz); every step's inputs
#: and trace stay in memory for the report.
MAX_STEPS = 200_000


def step_stamps(odometry: Trajectory, step_hz: float | None, *, source: str) -> list[int]:
    """Step stamps (ns) over the odometry's whole span: one per odometry pose, or a fixed rate
    of ``step_hz``. The step is the robot's localization step, so no map's span limits it.
    ``source`` names the odometry file in errors."""
    if len(odometry) == 0:
        raise InputError("the odometry has no poses: there is nothing to localize", source=source)
    start, end = int(odometry.stamps_ns[0]), int(odometry.stamps_ns[-1])
    if step_hz is None:
        count = len(odometry)
    else:
        period_ns = max(round(1e9 / step_hz), 1)
        count = (end - start) // period_ns + 1
    if count > MAX_STEPS:
        raise InputError(
            f"{count} steps over {ns_to_seconds(end - start):.1f} s of odometry exceed the limit "
            f"of {MAX_STEPS}; lower --step-hz",
            source=source,
            field="--step-hz",
        )
    if step_hz is None:
        return [int(s) for s in odometry.stamps_ns]
    return list(range(start, end + 1, period_ns))


def summary_tables(run: OfflineRun, params: SelectorParams) -> list[Table]:
    """Rich tables: outcome counts and, per map, steps selected and exclusions."""
    outcome = Table(
        title=f"selector (w={params.window}, alpha={params.alpha:g}, "
        f"e_th={params.e_th_m:g} m, max age {params.max_age_s:g} s, "
        f"late up to {params.gap_s:g} s, "
        f"on empty {params.on_empty.value}, removal x{params.removal_factor:g} "
        f"+{params.removal_margin:g}, "
        f"{'bridged' if params.bridge_gaps else 'no bridged'} gaps, "
        f"start quorum {params.start_quorum})"
    )
    outcome.add_column("steps")
    for status in run.status_counts():
        outcome.add_column(status.value)
    outcome.add_column("switches")
    outcome.add_row(
        str(len(run.results)),
        *(str(c) for c in run.status_counts().values()),
        str(run.switches()),
    )
    per_map = Table(title="maps")
    for column in ("map", "selected steps", "left valid set", "valid at end"):
        per_map.add_column(column)
    final = set(run.results[-1].trace.valid) if run.results else set()
    exclusions = run.exclusions()
    for name, count in run.selection_counts().items():
        per_map.add_row(name, str(count), str(exclusions[name]), "yes" if name in final else "no")
    return [outcome, per_map]


def table_ii_table(errors: Mapping[str, NDArray[np.float64]], title: str) -> Table:
    """The paper's Table II layout: maximum and mean ± SD of the planar position error."""
    table = Table(title=title)
    for column in ("output", "Maximum [m]", "Mean ± SD [m]", "steps with error"):
        table.add_column(escape(column))
    for row in table_ii(dict(errors)):
        maximum, mean_sd = format_stats(row.stats)
        counted = row.stats.count if row.stats is not None else 0
        label = "selected map" if row.label == "selected" else row.label
        table.add_row(label, maximum, mean_sd, f"{counted}/{row.steps}")
    return table


def output_paths(out: Path, *, plot: bool = False) -> list[Path]:
    """What :func:`write_outputs` writes into ``out``."""
    names = ["selected.tum", "trace.csv", *(["fig4.png"] if plot else [])]
    return [out / name for name in names]


def output_writers(
    out: Path,
    run: OfflineRun,
    errors: Mapping[str, NDArray[np.float64]] | None,
    *,
    plot: bool = False,
) -> dict[Path, Writer]:
    """``selected.tum`` and ``trace.csv`` (with error columns when ground truth was given), and
    ``fig4.png`` when ``plot``, for :func:`robotstack.outputs.write_outputs` (one run's files
    appear together or not at all)."""
    selected, trace, *figure = output_paths(out, plot=plot)
    extra = error_columns(errors) if errors is not None else None
    writers: dict[Path, Writer] = {
        selected: lambda path: write_tum(path, run.selected_trajectory()),
        trace: lambda path: write_trace_csv(path, run.traces, extra_columns=extra),
    }
    for path in figure:
        writers[path] = lambda temporary: plot_fig4(temporary, run.traces, errors)
    return writers


def select_trajectories(
    maps: Mapping[str, Trajectory],
    odometry: Trajectory,
    params: SelectorParams,
    *,
    stamps: list[int],
    policy: StepPolicy,
) -> OfflineRun:
    """Run the selector over TUM trajectories (one per map, in order, plus odometry) at the
    given step stamps (ns)."""
    odom = EstimateBuffer.from_trajectory(odometry, source="odometry", frame=ODOM_FRAME)
    buffers = {
        name: EstimateBuffer.from_trajectory(traj, source=name, frame=name)
        for name, traj in maps.items()
    }
    steps = form_steps(
        stamps,
        odom=odom,
        maps=buffers,
        policy=policy,
        max_age_ns=params.max_age_ns,
        jump_m=params.e_th_m,
    )
    return run_offline(steps, MapSelector(list(buffers), params))


@click.command()
@click.option(
    "--odom",
    "odom_path",
    type=click.Path(dir_okay=False, path_type=Path),
    required=True,
    help="Interoceptive (wheel odometry) trajectory, TUM.",
)
@click.option(
    "--map",
    "map_specs",
    multiple=True,
    required=True,
    metavar="NAME=FILE",
    help="A map localizer's trajectory, TUM; repeat per map (order breaks ties).",
)
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    required=True,
    help="Directory for selected.tum and trace.csv.",
)
@click.option(
    "--gt",
    "gt_path",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Ground truth, TUM, in the maps' frame: print the Table II errors.",
)
@click.option(
    "--config",
    "config_path",
    type=click.Path(dir_okay=False, path_type=Path),
    help="TOML file with a [selector] table.",
)
@click.option("--window", type=click.IntRange(min=1), help="w (steps). Default 100.")
@click.option("--alpha", type=click.FloatRange(0.0, 1.0), help="alpha of eq. (4). Default 0.2.")
@click.option(
    "--e-th", "e_th_m", type=click.FloatRange(min=0.0, min_open=True), help="e_th (m). Default 0.2."
)
@click.option(
    "--max-age",
    "max_age_s",
    type=click.FloatRange(min=0.0, min_open=True),
    help="Pose age (s) beyond which a source is not fresh (not compared). Default 0.2.",
)
@click.option(
    "--max-gap",
    "max_gap_s",
    type=click.FloatRange(min=0.0),
    help="Pose age (s) up to which a source that is not fresh is late, not missing: it keeps "
    "its window and M_pos place. Default 1.5 times --max-age.",
)
@click.option(
    "--on-empty",
    type=click.Choice([p.value for p in EmptySetPolicy]),
    help="When every compared valid map went missing: reinit (default), restart or hold.",
)
@click.option(
    "--removal-factor",
    type=click.FloatRange(min=1.0),
    help="Algorithm 1 removes a map only if its v exceeds the other's by this factor. Default 1.",
)
@click.option(
    "--removal-margin",
    type=click.FloatRange(min=0.0),
    help="... and by this absolute margin (v's unit). Default 0.",
)
@click.option(
    "--bridge-gaps/--no-bridge-gaps",
    default=None,
    help="A map back from a gap of at most w/2 steps near its last pose carried by odometry "
    "keeps its window (default), or every gap restarts the window.",
)
@click.option(
    "--start-quorum",
    type=click.IntRange(min=1),
    help="Maps with full windows that must agree before the first comparison starts. "
    "Default 2; 1 is the paper's start.",
)
@click.option(
    "--policy",
    type=click.Choice([p.value for p in StepPolicy]),
    default=StepPolicy.INTERPOLATE.value,
    show_default=True,
    help="How a step's pose is taken from each stream.",
)
@click.option(
    "--step-hz",
    type=click.FloatRange(min=0.0, min_open=True),
    help="Fixed step rate (Hz) over the odometry's span; default: one step per odometry pose.",
)
@click.option("--plot", is_flag=True, help="Also write fig4.png (v, error, M_pos over steps).")
@click.option("--force", is_flag=True, help="Replace outputs that exist in OUT.")
def select(
    *,
    odom_path: Path,
    map_specs: tuple[str, ...],
    out: Path,
    gt_path: Path | None,
    config_path: Path | None,
    window: int | None,
    alpha: float | None,
    e_th_m: float | None,
    max_age_s: float | None,
    max_gap_s: float | None,
    on_empty: str | None,
    removal_factor: float | None,
    removal_margin: float | None,
    bridge_gaps: bool | None,
    start_quorum: int | None,
    policy: str,
    step_hz: float | None,
    plot: bool,
    force: bool,
) -> None:
    """Run the multi-map selector offline: writes selected.tum and trace.csv to OUT.

    \b
    Example:
      robotstack select --odom odom.tum --map map1=m1.tum --map map2=m2.tum \\
        --out sel --gt gt.tum
    """
    map_paths = parse_map_option(map_specs)
    given = {
        (key, flag): value
        for key, flag, value in (
            ("window", "--window", window),
            ("alpha", "--alpha", alpha),
            ("e_th_m", "--e-th", e_th_m),
            ("max_age_s", "--max-age", max_age_s),
            ("max_gap_s", "--max-gap", max_gap_s),
            ("on_empty", "--on-empty", on_empty),
            ("removal_factor", "--removal-factor", removal_factor),
            ("removal_margin", "--removal-margin", removal_margin),
            ("bridge_gaps", "--bridge-gaps", bridge_gaps),
            ("start_quorum", "--start-quorum", start_quorum),
        )
        if value is not None
    }
    view = load_layered(
        defaults={},
        path=config_path,
        environ=os.environ,
        flags={"selector": {key: value for (key, _), value in given.items()}},
        flag_names={f"selector.{key}": flag for key, flag in given},
    )
    params = SelectorParams.from_config(view.table("selector"))
    trajectories = {name: read_tum(path) for name, path in map_paths.items()}
    odometry = read_tum(odom_path)
    stamps = step_stamps(odometry, step_hz, source=str(odom_path))
    truth = None
    if gt_path is not None:
        truth = EstimateBuffer.from_trajectory(read_tum(gt_path), source="truth", frame="map")
    check_outputs(output_paths(out, plot=plot), force=force, create_parents=True)
    run = select_trajectories(
        trajectories, odometry, params, stamps=stamps, policy=StepPolicy(policy)
    )
    errors = None
    if truth is not None:
        errors = step_errors(run, truth, max_age_ns=params.max_age_ns)
    write_outputs(output_writers(out, run, errors, plot=plot), force=force, create_parents=True)
    console = Console()
    for table in summary_tables(run, params):
        console.print(table)
    if errors is not None:
        console.print(table_ii_table(errors, "localization error vs ground truth (Table II)"))
    span = ns_to_seconds(stamps[-1] - stamps[0])
    console.print(
        f"{len(stamps)} steps over {span:.1f} s of odometry; a selected pose over "
        f"{run.selected_share():.1%} of that span"
    )
    console.print(f"wrote {out / 'selected.tum'}, {out / 'trace.csv'}")
