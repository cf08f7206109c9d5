"""Experiment: the selector on realistic pose streams (gaps, late frames, late starters).

Run: .venv/bin/python benchmarks/selection_gaps.py [--drives 15] [--first-seed 0] [--quick]

Draws drives with :func:`robotstack.selection.streams.generate_drive` (60-300 s, 3-6 maps, one
map wrong throughout, LOST stretches, relocalization jumps, late starts, dropped frames, clock
offsets), runs ``select``'s offline path (one step per odometry pose) under each configuration
and prints, per configuration over all drives:

- coverage: share of the steps with at least one fresh map pose that have a selected pose
  (goal >= 90 %), as the minimum and median over drives, and how many drives reach the goal;
- mean error of the selected output against ground truth, and how many drives have it at or
  below the best single map's mean error (each map over its own fresh steps);
- the largest selected error over all drives.

Then, per drive under the default configuration (and, to compare, with ``max_gap_s`` at
``max_age_s``, where no pose is ever late): the maps, the coverage, where the rest of the fresh
time went (warming up at the start, warming up later, no valid map, no fresh map), the share
of the fresh time at which no map was within e_th of the truth ("no right": only a wrong pose
could have been selected there), the selected and the best single map's mean error and the
largest selected error. ``--quick`` runs only
these two configurations, ``--config LABEL`` (repeatable) only the configurations named.
"""

from __future__ import annotations

import argparse
import statistics
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from robotstack.cli.select import select_trajectories, step_stamps
from robotstack.selection import EmptySetPolicy, SelectionResult, SelectorParams
from robotstack.selection.report import SELECTED, error_stats, fresh_coverage, step_errors
from robotstack.selection.steps import EstimateBuffer, StepPolicy
from robotstack.selection.streams import generate_drive
from robotstack.selection.trace import InputState, SelectionStatus

DEFAULT = SelectorParams()
CONFIGS: dict[str, tuple[SelectorParams, StepPolicy]] = {
    "default (interpolate, reinit)": (DEFAULT, StepPolicy.INTERPOLATE),
    "latest": (DEFAULT, StepPolicy.LATEST),
    "on_empty=hold": (replace(DEFAULT, on_empty=EmptySetPolicy.HOLD), StepPolicy.INTERPOLATE),
    "on_empty=restart": (
        replace(DEFAULT, on_empty=EmptySetPolicy.RESTART),
        StepPolicy.INTERPOLATE,
    ),
    "removal_factor=2": (replace(DEFAULT, removal_factor=2.0), StepPolicy.INTERPOLATE),
    "removal_margin=0.005": (replace(DEFAULT, removal_margin=0.005), StepPolicy.INTERPOLATE),
    "window=50": (replace(DEFAULT, window=50), StepPolicy.INTERPOLATE),
    "bridge_gaps=false": (replace(DEFAULT, bridge_gaps=False), StepPolicy.INTERPOLATE),
    "start_quorum=1 (paper's start)": (replace(DEFAULT, start_quorum=1), StepPolicy.INTERPOLATE),
    "max_gap_s=0.2 (no late poses)": (replace(DEFAULT, max_gap_s=0.2), StepPolicy.INTERPOLATE),
}
#: The configurations of the per-drive table.
PER_DRIVE = ("default (interpolate, reinit)", "max_gap_s=0.2 (no late poses)")
#: Where the fresh time without a selected pose went, in the per-drive table.
LOSSES = ("start", "warm-up", "no valid", "no fresh")


@dataclass(frozen=True)
class DriveResult:
    """One drive under one configuration."""

    maps: int
    coverage: float
    mean_m: float
    max_m: float
    best_single_mean_m: float
    #: Share of the fresh steps lost to each of :data:`LOSSES`.
    losses: dict[str, float]
    #: Share of the fresh steps at which no map's pose lies within e_th of the truth: nothing
    #: right could be selected there, so coverage above ``1 - no_right_map`` needs a wrong pose.
    no_right_map: float


def run_drive(seed: int, params: SelectorParams, policy: StepPolicy) -> DriveResult:
    """Coverage and errors of one drive."""
    drive = generate_drive(seed)
    stamps = step_stamps(drive.odometry, None, source=f"drive {seed}")
    run = select_trajectories(
        drive.map_trajectories(), drive.odometry, params, stamps=stamps, policy=policy
    )
    truth = EstimateBuffer.from_trajectory(drive.truth, source="truth", frame="map")
    errors = step_errors(run, truth, max_age_ns=params.max_age_ns)
    selected = error_stats(errors[SELECTED])
    singles = [s.mean_m for name, e in errors.items() if name != SELECTED if (s := error_stats(e))]
    return DriveResult(
        len(drive.maps),
        fresh_coverage(run),
        selected.mean_m if selected else float("nan"),
        selected.max_m if selected else float("nan"),
        min(singles),
        _losses(run.results, params.window),
        _no_right_map(run.results, errors, params.e_th_m),
    )


def _no_right_map(
    results: list[SelectionResult], errors: dict[str, NDArray[np.float64]], e_th_m: float
) -> float:
    """Share of the steps with a fresh map pose at which no map's compared pose is within
    ``e_th_m`` of the truth (maps' errors from :func:`step_errors`)."""
    maps = [name for name in errors if name != SELECTED]
    fresh = [
        k
        for k, r in enumerate(results)
        if any(m.input is InputState.OK for m in r.trace.maps.values())
    ]
    wrong = [k for k in fresh if not any(errors[name][k] < e_th_m for name in maps)]
    return len(wrong) / len(fresh) if fresh else 0.0


def _losses(results: list[SelectionResult], window: int) -> dict[str, float]:
    """Share of the steps with a fresh map pose that have no selected pose, by what the
    selector was doing: warming up over the first ``window`` steps (the odometry's first
    window), warming up later (windows refilling after the valid set emptied), no valid map,
    or every compared map late."""
    fresh = [r for r in results if any(m.input is InputState.OK for m in r.trace.maps.values())]
    counts = dict.fromkeys(LOSSES, 0)
    for r in fresh:
        if r.status is SelectionStatus.WARMING_UP:
            counts["start" if r.trace.step < window else "warm-up"] += 1
        elif r.status is SelectionStatus.NO_VALID_MAP:
            counts["no valid"] += 1
        elif r.status is SelectionStatus.NO_FRESH_MAP:
            counts["no fresh"] += 1
    return {k: c / len(fresh) if fresh else 0.0 for k, c in counts.items()}


def _print_per_drive(label: str, seeds: range, results: list[DriveResult]) -> None:
    print(f"\nper drive, {label}:")
    losses = " ".join(f"{k:>9}" for k in LOSSES)
    print(f"seed maps coverage {losses}  no right    mean best map    max")
    for seed, r in zip(seeds, results, strict=True):
        lost = " ".join(f"{r.losses[k]:>9.1%}" for k in LOSSES)
        print(
            f"{seed:>4} {r.maps:>4} {r.coverage:>8.1%} {lost} {r.no_right_map:>9.1%} "
            f"{r.mean_m:>7.3f} {r.best_single_mean_m:>8.3f} {r.max_m:>6.2f}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drives", type=int, default=15)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="only the per-drive configurations")
    parser.add_argument(
        "--config",
        action="append",
        choices=list(CONFIGS),
        help="run only this configuration (repeatable; no per-drive tables)",
    )
    args = parser.parse_args()
    seeds = range(args.first_seed, args.first_seed + args.drives)
    print(f"{args.drives} drives, seeds {seeds.start}-{seeds.stop - 1}")
    header = (
        f"{'configuration':32} {'coverage min/median':>20} {'>=90%':>6} "
        f"{'mean err median [m]':>20} {'<=best':>7} {'max err [m]':>12}"
    )
    print(header)
    per_drive: dict[str, list[DriveResult]] = {}
    for label, (params, policy) in CONFIGS.items():
        if (args.quick and label not in PER_DRIVE) or (args.config and label not in args.config):
            continue
        results = [run_drive(seed, params, policy) for seed in seeds]
        per_drive[label] = results
        coverage = [r.coverage for r in results]
        means = [r.mean_m for r in results]
        reached = sum(c >= 0.9 for c in coverage)
        better = sum(r.mean_m <= r.best_single_mean_m for r in results)
        print(
            f"{label:32} {min(coverage):>9.1%} / {statistics.median(coverage):>7.1%} "
            f"{reached:>3}/{len(results):<2} {statistics.median(means):>20.3f} "
            f"{better:>4}/{len(results):<2} {np.nanmax([r.max_m for r in results]):>12.2f}"
        )
    if args.config:
        return
    best = [r.best_single_mean_m for r in per_drive[PER_DRIVE[0]]]
    print(f"best single map's mean error, median over drives: {statistics.median(best):.3f} m")
    for label in PER_DRIVE:
        _print_per_drive(label, seeds, per_drive[label])


if __name__ == "__main__":
    main()
