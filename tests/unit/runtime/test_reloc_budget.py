"""The per-frame relocalization budget: at most one try per frame across maps, round-robin over
the lost maps, a deferral never a pose (the visual localizer's side is in
tests/unit/visual/test_localizer_reloc_permit.py); the map process's idle gate: a lost map
waits while a newer frame does, up to its longest wait."""

from __future__ import annotations

import pytest

from robotstack.runtime.reloc_budget import IdleGate, RelocalizationBudget


def test_one_try_per_frame_and_the_lost_maps_take_turns() -> None:
    budget = RelocalizationBudget(1)
    granted = []
    for frame in range(6):  # two lost maps that ask on every frame (no interval of their own)
        stamp = frame * 66_666_667
        granted.append([name for name in ("map3", "map4") if budget.permit(name, stamp)])
    assert granted == [["map3"], ["map4"], ["map3"], ["map4"], ["map3"], ["map4"]]
    assert (budget.granted, budget.deferred) == (6, 6)


def test_a_map_that_was_refused_goes_first_on_the_next_frame_whatever_the_order() -> None:
    budget = RelocalizationBudget(1)
    assert budget.permit("map1", 1)
    assert not budget.permit("map2", 1)
    # map1 comes first again in the pipeline's order, but map2 waited: its turn
    assert not budget.permit("map1", 2)
    assert budget.permit("map2", 2)
    assert budget.permit("map1", 3)
    assert not budget.permit("map2", 3)


def test_a_waiting_map_that_stops_asking_holds_the_others_back_one_frame_at_most() -> None:
    budget = RelocalizationBudget(1)
    assert budget.permit("map1", 1) and not budget.permit("map2", 1)
    assert not budget.permit("map1", 2)  # map2 waited longer; it tracks again and never asks
    assert budget.permit("map1", 3)


def test_a_larger_budget_grants_more_tries_per_frame() -> None:
    budget = RelocalizationBudget(2)
    assert [budget.permit(n, 5) for n in ("a", "b", "c")] == [True, True, False]
    assert [budget.permit(n, 6) for n in ("a", "b", "c")] == [False, False, True]


def test_install_gives_the_budget_only_to_permit_takers() -> None:
    class Taker:
        reloc_permit = None

    class Other:
        pass

    taker = Taker()
    budget = RelocalizationBudget()
    assert budget.install([("m1", taker), ("m2", Other())]) == ["m1"]
    assert taker.reloc_permit is not None and taker.reloc_permit(7)
    assert not taker.reloc_permit(7)  # the frame's one try is used


def test_a_budget_below_one_is_refused() -> None:
    with pytest.raises(ValueError, match="per_frame"):
        RelocalizationBudget(0)


def test_an_exempt_map_is_always_granted_and_uses_no_budget() -> None:
    budget = RelocalizationBudget(1)
    budget.exempt = frozenset({"map1"})
    assert budget.permit("map1", 1) and budget.permit("map1", 1)  # tracking just failed
    assert budget.permit("map3", 1)  # the frame's one try is still there for a lost map
    assert not budget.permit("map4", 1)
    assert (budget.granted, budget.deferred) == (1, 1)


def test_the_idle_gate_holds_a_lost_map_back_while_a_newer_frame_waits() -> None:
    gate = IdleGate(max_wait_ns=500)
    assert gate.allow("map3", 0, newer_waiting=True)  # never ran: runs whatever waits
    assert not gate.allow("map3", 100, newer_waiting=True)
    assert not gate.allow("map3", 499, newer_waiting=True)
    assert gate.skipped == 2
    assert gate.allow("map3", 600, newer_waiting=False)  # idle: runs


def test_the_idle_gate_lets_a_map_run_once_it_waited_max_wait_of_frame_time() -> None:
    gate = IdleGate(max_wait_ns=500)
    assert gate.allow("map3", 0, newer_waiting=False)
    assert not gate.allow("map3", 499, newer_waiting=True)
    assert gate.allow("map3", 500, newer_waiting=True)  # overdue: the process is always behind
    assert not gate.allow("map3", 600, newer_waiting=True)
    assert gate.allow("map3", 100, newer_waiting=True)  # the stream went back (a replay restart)
    assert gate.allow("map4", 600, newer_waiting=True)  # each map waits on its own


def test_the_idle_gate_wants_a_positive_wait() -> None:
    with pytest.raises(ValueError, match="max_wait_ns"):
        IdleGate(max_wait_ns=0)
