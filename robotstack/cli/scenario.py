"""``robotstack scenario``: the embedded-default main job. Generates the synthetic four-map
scenario, runs the selector on it and prints the paper's Table II layout."""

from __future__ import annotations

import functools
from dataclasses import replace
from pathlib import Path

import click
import numpy as np
from numpy.typing import NDArray
from rich.console import Console
from rich.table import Table

from robotstack.cli.select import output_paths, output_writers, summary_tables, table_ii_table
from robotstack.estimate import PoseEstimate
from robotstack.outputs import Writer, check_outputs, write_outputs
from robotstack.selection import MapSelector, SelectorParams
from robotstack.selection.offline import OfflineRun, run_offline
from robotstack.selection.report import (
    SELECTED,
    argmin_v_errors,
    error_stats,
    format_stats,
    step_errors,
)
from robotstack.selection.scenario import Scenario, generate
from robotstack.selection.steps import StepPolicy, form_steps
from robotstack.tum import Trajectory, write_tum


def _ok_trajectory(estimates: list[PoseEstimate]) -> Trajectory:
    """The OK estimates of a stream as a trajectory (a TUM file cannot say LOST: it omits)."""
    kept = [e for e in estimates if e.ok and e.pose is not None]
    return Trajectory.from_poses2d([e.stamp_ns for e in kept], [e.pose for e in kept if e.pose])


def input_writers(out: Path, scenario: Scenario) -> dict[Path, Writer]:
    """``gt.tum``, ``odom.tum`` and ``<map>.tum``: the inputs ``robotstack select`` takes."""
    trajectories = {
        "gt": scenario.truth_trajectory(),
        "odom": _ok_trajectory(scenario.odom),
        **{name: _ok_trajectory(estimates) for name, estimates in scenario.maps.items()},
    }
    return {
        out / f"{name}.tum": functools.partial(write_tum, trajectory=trajectory)
        for name, trajectory in trajectories.items()
    }


def _run(
    generated: Scenario, params: SelectorParams
) -> tuple[OfflineRun, dict[str, NDArray[np.float64]]]:
    """The selector over the scenario's steps and its per-step errors against ground truth."""
    odom, maps, truth = generated.buffers()
    steps = form_steps(
        generated.stamps_ns,
        odom=odom,
        maps=maps,
        policy=StepPolicy.INTERPOLATE,
        max_age_ns=params.max_age_ns,
        jump_m=params.e_th_m,
    )
    run = run_offline(steps, MapSelector(list(maps), params))
    return run, step_errors(run, truth, max_age_ns=params.max_age_ns)


@click.command()
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed.")
@click.option(
    "--laps",
    type=click.FloatRange(min=1.0),
    default=2.0,
    show_default=True,
    help="Loops of the ~50 m route.",
)
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    help="Write the inputs (gt, odom, map TUM files), selected.tum and trace.csv.",
)
@click.option("--plot", is_flag=True, help="With --out, also write fig4.png.")
@click.option("--force", is_flag=True, help="Replace files that exist in OUT.")
def scenario(seed: int, laps: float, out: Path | None, plot: bool, force: bool) -> None:
    """Synthetic multi-map scenario: 4 maps with error bursts, odometry with drift.

    \b
    Example:
      robotstack scenario --laps 1 --out scenario-out --plot
    """
    generated = generate(seed, laps=laps)
    if out is not None:
        inputs = [out / f"{name}.tum" for name in ("gt", "odom", *generated.maps)]
        check_outputs([*inputs, *output_paths(out, plot=plot)], force=force, create_parents=True)
    params = SelectorParams()
    run, errors = _run(generated, params)
    console = Console()
    bursts = Table(title=f"scenario (seed {seed}): error bursts (steps)")
    for column in ("map", "kind", "steps", "detail"):
        bursts.add_column(column)
    for b in generated.bursts:
        bursts.add_row(b.map_name, b.kind, f"{b.start_step}-{b.end_step}", b.detail)
    console.print(bursts)
    for table in summary_tables(run, params):
        console.print(table)
    console.print(table_ii_table(errors, "localization error vs ground truth (Table II layout)"))
    naive = error_stats(argmin_v_errors(run, errors))
    if naive is not None:
        maximum, mean_sd = format_stats(naive)
        console.print(
            f"ablation, argmin v over all maps without the valid set: max {maximum} m, "
            f"mean ± SD {mean_sd} m"
        )
    for label, ablation in (
        ("removal factor 2", replace(params, removal_factor=2.0)),
        ("removal margin 0.005", replace(params, removal_margin=0.005)),
    ):
        _, ablation_errors = _run(generated, ablation)
        stats = error_stats(ablation_errors[SELECTED])
        if stats is not None:
            maximum, mean_sd = format_stats(stats)
            console.print(
                f"ablation, Algorithm 1 with {label}: max {maximum} m, mean ± SD {mean_sd} m"
            )
    selected = error_stats(errors[SELECTED])
    worst = [s.max_m for name, v in errors.items() if name != SELECTED if (s := error_stats(v))]
    if selected is not None and worst:
        console.print(
            f"selected output: max {selected.max_m:.2f} m over {selected.count} steps; "
            f"single maps: max {min(worst):.2f}-{max(worst):.2f} m"
        )
    if out is not None:
        writers = input_writers(out, generated) | output_writers(out, run, errors, plot=plot)
        write_outputs(writers, force=force, create_parents=True)
        console.print(
            f"wrote {out}/: gt.tum odom.tum map*.tum selected.tum trace.csv"
            + (" fig4.png" if plot else "")
        )
