from __future__ import annotations

import itertools

import pytest

from robotstack.clock import Clock, ManualClock, MonotonicClock, StampMapper


def test_manual_clock_steps_and_refuses_going_back() -> None:
    clock = ManualClock(10)
    assert clock.advance(5) == 15
    assert clock.advance_s(0.5) == 500_000_015
    clock.set(600_000_000)
    with pytest.raises(ValueError):
        clock.set(1)
    with pytest.raises(ValueError):
        clock.advance(-1)


def test_clocks_satisfy_protocol() -> None:
    assert isinstance(ManualClock(), Clock)
    real = MonotonicClock()
    assert isinstance(real, Clock)
    assert real.now_ns() <= real.now_ns()


def test_stamp_mapper_learns_minimum_delay() -> None:
    mapper = StampMapper()
    wall = 1_700_000_000_000_000_000
    assert mapper.map(wall, 1_000) == 1_000
    # a later sample with less transport delay tightens the offset
    assert mapper.map(wall + 100, 1_050) == 1_050
    assert mapper.map(wall + 200, 1_400) == 1_150


def test_stamp_mapper_survives_wall_clock_step() -> None:
    """An NTP step of the foreign clock must not make mapped stamps jump or run backwards."""
    mapper = StampMapper(jump_threshold_ns=500_000_000)
    wall = 1_700_000_000_000_000_000
    stack = 5_000_000_000
    period = 20_000_000
    mapped = [mapper.map(wall + i * period, stack + i * period + 1_000) for i in range(10)]
    wall -= 3_600 * 1_000_000_000  # wall clock stepped back one hour
    mapped += [mapper.map(wall + i * period, stack + i * period + 1_000) for i in range(10, 20)]
    diffs = [b - a for a, b in itertools.pairwise(mapped)]
    assert all(d >= 0 for d in diffs)
    assert max(diffs) <= period
    assert mapper.resyncs == 1


def test_stamp_mapper_keeps_late_burst_at_true_times() -> None:
    """Frames handled late in one burst (a stalled process) keep their real spacing: the
    offset learned before the stall stays, nothing is re-learned."""
    mapper = StampMapper(jump_threshold_ns=500_000_000)
    wall = 1_700_000_000_000_000_000
    stack = 5_000_000_000
    period = 20_000_000
    for i in range(10):
        mapper.map(wall + i * period, stack + i * period + 100_000)
    handled = stack + 10 * period + 2_000_000_000  # 2 s stall, then 10 frames at once
    burst = [mapper.map(wall + i * period, handled) for i in range(10, 20)]
    assert [b - a for a, b in itertools.pairwise(burst)] == [period] * 9
    assert burst[0] == stack + 10 * period + 100_000
    assert mapper.resyncs == 0


def test_stamp_mapper_takes_forward_step_at_once() -> None:
    mapper = StampMapper(jump_threshold_ns=500_000_000)
    wall = 1_700_000_000_000_000_000
    period = 20_000_000
    mapped = [mapper.map(wall + i * period, 1_000_000_000 + i * period) for i in range(5)]
    wall += 3_600 * 1_000_000_000  # wall clock stepped forward one hour
    mapped += [mapper.map(wall + i * period, 1_000_000_000 + i * period) for i in range(5, 10)]
    assert [b - a for a, b in itertools.pairwise(mapped)] == [period] * 9
    assert mapper.resyncs == 1
