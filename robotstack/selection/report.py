"""Localization error against ground truth in the layout of the paper's Table II: maximum and
mean ± SD of the planar position error, for the selected output and for each map."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from robotstack.errors import InputError
from robotstack.selection.offline import OfflineRun
from robotstack.selection.steps import EstimateBuffer, StepPolicy
from robotstack.selection.trace import InputState

#: Row label of the selector's output.
SELECTED = "selected"


@dataclass(frozen=True, slots=True)
class ErrorStats:
    """Planar position error (m) over ``count`` steps: maximum, mean and population SD."""

    max_m: float
    mean_m: float
    sd_m: float
    count: int


@dataclass(frozen=True, slots=True)
class ErrorRow:
    """One row of Table II: a label (``selected`` or a map name), its statistics (``None`` when
    no step had both a pose and ground truth) and the number of steps in the run."""

    label: str
    stats: ErrorStats | None
    steps: int


def error_stats(errors_m: NDArray[np.float64]) -> ErrorStats | None:
    """Statistics of the finite entries of ``errors_m`` (NaN marks "no pose at this step")."""
    finite = errors_m[np.isfinite(errors_m)]
    if finite.size == 0:
        return None
    return ErrorStats(float(finite.max()), float(finite.mean()), float(finite.std()), finite.size)


def step_errors(
    run: OfflineRun, ground_truth: EstimateBuffer, *, max_age_ns: int
) -> dict[str, NDArray[np.float64]]:
    """Per-step planar error (m) of the selected pose (key :data:`SELECTED`) and of each map's
    pose as the selector compared it (brought to the odometry's stamp); NaN where there was no
    usable pose or no ground truth (interpolated at the step within ``max_age_ns``)."""
    if SELECTED in run.map_names:
        raise InputError(f"a map may not be named {SELECTED!r} in an error report", field=SELECTED)
    n = len(run.results)
    errors = {label: np.full(n, np.nan) for label in (SELECTED, *run.map_names)}
    for index, (step, result) in enumerate(zip(run.steps, run.results, strict=True)):
        truth = ground_truth.sample(step.stamp_ns, StepPolicy.INTERPOLATE, max_age_ns)
        if truth is None or truth.pose is None or not truth.ok:
            continue
        if step.stamp_ns - truth.stamp_ns > max_age_ns:
            continue
        if result.pose is not None:
            errors[SELECTED][index] = result.pose.distance_to(truth.pose)
        for name, m in result.trace.maps.items():
            if m.pose is not None:
                errors[name][index] = m.pose.distance_to(truth.pose)
    return errors


def table_ii(errors: dict[str, NDArray[np.float64]]) -> list[ErrorRow]:
    """Rows of Table II from :func:`step_errors`, the selected output first."""
    return [ErrorRow(label, error_stats(values), len(values)) for label, values in errors.items()]


def format_stats(stats: ErrorStats | None) -> tuple[str, str]:
    """``("max", "mean ± SD")`` in metres with two decimals, as in the paper."""
    if stats is None:
        return ("-", "-")
    return (f"{stats.max_m:.2f}", f"{stats.mean_m:.2f} ± {stats.sd_m:.2f}")


def argmin_v_errors(run: OfflineRun, errors: dict[str, NDArray[np.float64]]) -> NDArray[np.float64]:
    """Ablation: per-step error of eq. (6) taken over every map with a defined v, ignoring the
    valid set (what simply picking the smallest v does, which the paper's trap defeats)."""
    out = np.full(len(run.results), np.nan)
    for index, result in enumerate(run.results):
        candidates = [(m.v, name) for name, m in result.trace.maps.items() if m.v is not None]
        if candidates:
            out[index] = errors[min(candidates)[1]][index]
    return out


def fresh_coverage(run: OfflineRun) -> float:
    """Share (0 to 1) of the steps at which at least one map had a fresh pose that have a
    selected pose; 1 when no step had one."""
    fresh = [any(m.input is InputState.OK for m in r.trace.maps.values()) for r in run.results]
    selected = [r.ok for r, f in zip(run.results, fresh, strict=True) if f]
    return sum(selected) / len(selected) if selected else 1.0
