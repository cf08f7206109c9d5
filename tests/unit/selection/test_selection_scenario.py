"""The synthetic scenario run through the selector: the paper's claims, computed."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from numpy.typing import NDArray

from robotstack.selection import MapSelector, SelectorParams
from robotstack.selection.offline import OfflineRun, run_offline
from robotstack.selection.report import SELECTED, argmin_v_errors, error_stats, step_errors
from robotstack.selection.scenario import Scenario, generate, loop_length_m, loop_pose
from robotstack.selection.steps import StepPolicy, form_steps

PARAMS = SelectorParams()
Errors = dict[str, NDArray[np.float64]]
Seed0 = tuple[Scenario, OfflineRun, Errors]


def run(scenario: Scenario) -> tuple[OfflineRun, Errors]:
    odom, maps, truth = scenario.buffers()
    steps = form_steps(
        scenario.stamps_ns,
        odom=odom,
        maps=maps,
        policy=StepPolicy.INTERPOLATE,
        max_age_ns=PARAMS.max_age_ns,
    )
    result = run_offline(steps, MapSelector(list(maps), PARAMS))
    return result, step_errors(result, truth, max_age_ns=PARAMS.max_age_ns)


@pytest.fixture(scope="module")
def seed0() -> Seed0:
    scenario = generate(0)
    result, errors = run(scenario)
    return scenario, result, errors


def test_loop_is_closed_and_continuous() -> None:
    length = loop_length_m()
    assert 50.0 < length < 51.0
    assert loop_pose(0.0).distance_to(loop_pose(length - 1e-9)) < 1e-6
    samples = [loop_pose(0.05 * k) for k in range(int(length / 0.05))]
    assert max(a.distance_to(b) for a, b in itertools.pairwise(samples)) < 0.0501


def test_selected_output_stays_accurate_while_single_maps_fail(seed0: Seed0) -> None:
    _, result, errors = seed0
    selected = error_stats(errors[SELECTED])
    assert selected is not None
    assert selected.count == len(result.results) - PARAMS.window  # selected after warm-up
    assert selected.max_m < PARAMS.e_th_m
    for name in result.map_names:
        stats = error_stats(errors[name])
        assert stats is not None and stats.max_m > 3.0 * PARAMS.e_th_m


def test_bursts_are_detected_and_the_trap_stays_excluded(seed0: Seed0) -> None:
    scenario, result, _ = seed0
    traces = result.traces
    for burst in scenario.bursts:
        if burst.kind == "jump":
            at = traces[burst.start_step].maps[burst.map_name]
            assert not at.valid and at.event is not None and at.event.startswith("alg1:")
            assert traces[burst.start_step - 1].maps[burst.map_name].valid
            # Trap: w steps after the jump the map's v is back at the right maps' level, but the
            # map stays out until its offset is gone.
            trap = traces[burst.start_step + PARAMS.window + 5]
            wrong = trap.maps[burst.map_name].v
            right = [trap.maps[n].v for n in trap.valid]
            assert wrong is not None and all(v is not None for v in right)
            assert wrong < 2.0 * max(v for v in right if v is not None)
            for trace in traces[burst.start_step : burst.end_step]:
                assert burst.map_name not in trace.valid
                assert trace.selected != burst.map_name
            assert burst.map_name in traces[burst.end_step].valid
        if burst.kind == "lost":
            for trace in traces[burst.start_step : burst.end_step]:
                assert burst.map_name not in trace.valid


@pytest.mark.parametrize("seed", [1, 2])
def test_other_seeds_hold_too(seed: int) -> None:
    _, errors = run(generate(seed, laps=1.0))
    selected = error_stats(errors[SELECTED])
    assert selected is not None and selected.max_m < PARAMS.e_th_m


def test_generation_is_deterministic() -> None:
    a, b = generate(5, laps=1.0), generate(5, laps=1.0)
    assert a.maps["map3"][400].pose == b.maps["map3"][400].pose
    assert a.odom[-1].pose == b.odom[-1].pose


def test_the_trap_defeats_argmin_v_without_the_valid_set(seed0: Seed0) -> None:
    _, result, errors = seed0
    naive = error_stats(argmin_v_errors(result, errors))
    selected = error_stats(errors[SELECTED])
    assert naive is not None and selected is not None
    assert naive.max_m > 3.0 * PARAMS.e_th_m > selected.max_m
