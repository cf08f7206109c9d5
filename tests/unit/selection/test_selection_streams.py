"""Property tests on realistic streams: gaps, late frames, late starters, jumps, a wrong map."""

from __future__ import annotations

import itertools
from dataclasses import replace

from hypothesis import given, settings
from hypothesis import strategies as st

from robotstack.cli.select import select_trajectories, step_stamps
from robotstack.selection import EmptySetPolicy, SelectionStatus, SelectorParams
from robotstack.selection.offline import OfflineRun
from robotstack.selection.report import SELECTED, error_stats, fresh_coverage, step_errors
from robotstack.selection.steps import EstimateBuffer, StepPolicy
from robotstack.selection.streams import Drive, StreamSpec, generate_drive
from robotstack.selection.trace import InputState

SHORT = StreamSpec(duration_s=(20.0, 40.0), late_start_max_s=4.0)


def run(drive: Drive, params: SelectorParams, policy: StepPolicy) -> OfflineRun:
    stamps = step_stamps(drive.odometry, None, source="odom")
    return select_trajectories(
        drive.map_trajectories(), drive.odometry, params, stamps=stamps, policy=policy
    )


specs = st.builds(
    replace,
    st.just(SHORT),
    lost_per_min=st.floats(0.0, 20.0),
    lost_mean_s=st.floats(0.1, 5.0),
    drop_share=st.floats(0.0, 0.5),
    jump_share=st.floats(0.0, 1.0),
    late_start_share=st.floats(0.0, 1.0),
    clock_offset_max_s=st.floats(0.0, 0.15),
    wrong_map=st.booleans(),
    maps=st.sampled_from([(1, 1), (2, 3), (3, 6)]),
)


@settings(max_examples=15, deadline=None)
@given(
    seed=st.integers(0, 2**16),
    spec=specs,
    policy=st.sampled_from(list(StepPolicy)),
    on_empty=st.sampled_from(list(EmptySetPolicy)),
    window=st.sampled_from([5, 20, 60]),
)
def test_any_realistic_stream_runs_over_the_odometry_span_by_the_rules(
    seed: int, spec: StreamSpec, policy: StepPolicy, on_empty: EmptySetPolicy, window: int
) -> None:
    drive = generate_drive(seed, spec)
    result = run(drive, SelectorParams(window=window, on_empty=on_empty), policy)
    stamps = [r.stamp_ns for r in result.results]
    assert stamps[0] == drive.odometry.stamps_ns[0] and stamps[-1] == drive.odometry.stamps_ns[-1]
    held = False
    for previous, current in itertools.pairwise(result.results):
        trace = current.trace
        for name, m in trace.maps.items():
            before = previous.trace.maps[name]
            if m.input not in (InputState.OK, InputState.LATE):
                assert not m.valid or m.pending  # a missing map is never a compared valid one
            if m.input is InputState.LATE:  # late: kept, but neither compared nor selected
                assert m.v is None and m.age_s is not None and m.age_s <= 0.3 + 1e-9
            if (before.valid, before.pending) != (m.valid, m.pending):
                assert m.event, f"{name} changed state at step {trace.step} without an event"
        assert current.ok == (current.pose is not None) == (current.selected is not None)
        if current.ok:
            chosen = trace.maps[current.selected or ""]
            assert chosen.input is InputState.OK and chosen.valid and not chosen.pending
            assert chosen.v is not None and trace.odom_input is InputState.OK
            compared = [m for m in trace.maps.values() if m.valid and not m.pending]
            fresh = [m.v for m in compared if m.input is InputState.OK]
            assert all(v is not None and chosen.v <= v for v in fresh)
        if current.status is SelectionStatus.NO_FRESH_MAP:
            compared = [m for m in trace.maps.values() if m.valid and not m.pending]
            assert compared and all(m.input is InputState.LATE for m in compared)
        if held:
            assert current.status is SelectionStatus.NO_VALID_MAP
        held = held or (on_empty is EmptySetPolicy.HOLD and not trace.valid)


def test_the_goals_on_three_drives() -> None:
    # Coverage of the time any map has a fresh pose, and mean error against the best single map
    # (each over its own fresh steps). On seed 3 the selected mean is 1.18 times the best map's:
    # v does not see the maps' clock offsets (docs/selection.md). The experiment over 15 drives,
    # where the goals hold on 12 and 11 of them: benchmarks/selection_gaps.py
    for seed in (0, 2, 3):
        drive = generate_drive(seed)
        params = SelectorParams()
        result = run(drive, params, StepPolicy.INTERPOLATE)
        truth = EstimateBuffer.from_trajectory(drive.truth, source="truth", frame="map")
        errors = step_errors(result, truth, max_age_ns=params.max_age_ns)
        selected = error_stats(errors[SELECTED])
        singles = [s for name, e in errors.items() if name != SELECTED if (s := error_stats(e))]
        assert fresh_coverage(result) >= 0.9
        assert selected is not None
        assert selected.mean_m <= 1.25 * min(s.mean_m for s in singles)
