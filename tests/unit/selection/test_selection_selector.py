"""Behaviour of the selector: equations, Algorithms 1 and 2, and the decided open cases."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

import pytest
from selection_helpers import Driver, map_estimate, odom_estimate, path_pose, stamp

from robotstack.errors import InputError
from robotstack.estimate import PoseEstimate, Status
from robotstack.geometry import Pose2D, is_finite_pose
from robotstack.selection import (
    EmptySetPolicy,
    InputState,
    MapSelector,
    SelectionStatus,
    SelectorParams,
)

W = 10
PARAMS = SelectorParams(window=W, alpha=0.2, e_th_m=0.2, max_age_s=0.15, max_gap_s=0.3)
NAMES = ("a", "b", "c")
#: A pure translation: the error stays 0.94 m everywhere (a rotation would have a fixed point).
JUMP = Pose2D(0.8, -0.5, 0.0)


def offset(k: int, error: Pose2D) -> Pose2D:
    """The true pose at step ``k`` seen through a rigid map-frame error."""
    return error @ path_pose(k)


def test_warm_up_then_all_agreeing_maps_stay_valid() -> None:
    driver = Driver(NAMES, PARAMS)
    results = driver.run(5 * W)
    for result in results[:W]:
        assert result.status is SelectionStatus.WARMING_UP
        assert result.pose is None and not result.ok
    for result in results[W:]:
        assert result.status is SelectionStatus.SELECTED
        assert result.trace.valid == NAMES
        assert result.selected in NAMES
        assert result.pose == path_pose(result.trace.step)
    assert all(m.v is not None and m.v < 1e-9 for m in results[-1].trace.maps.values())


def test_indicators_follow_equations_1_to_4() -> None:
    # Map "a" moves 0.2 m and turns 0.05 rad per step; odometry 0.1 m and 0.03 rad.
    fast = Pose2D(0.2, 0.0, 0.05)
    selector = MapSelector(["a"], SelectorParams(window=3, alpha=0.25, e_th_m=0.2))
    result = None
    for k in range(5):
        result = selector.step(
            stamp(k),
            {"a": map_estimate("a", k, path_pose(k, fast))},
            odom_estimate(k, path_pose(k)),
        )
    assert result is not None
    trace = result.trace.maps["a"]
    assert trace.v_d == pytest.approx(0.1, abs=1e-12)
    assert trace.v_theta == pytest.approx(0.02, abs=1e-12)
    assert trace.v == pytest.approx(0.25 * 0.1 + 0.75 * 0.02, abs=1e-12)


def test_yaw_difference_is_wrapped_before_the_absolute_value() -> None:
    # The map turns 0.1 rad per step across +-pi; its per-step |dyaw| is 0.1, not ~2 pi.
    turning = Pose2D(0.1, 0.0, 0.1)
    start = Pose2D(0.0, 0.0, math.pi - 0.15)
    selector = MapSelector(["a"], SelectorParams(window=4))
    result = None
    for k in range(6):
        result = selector.step(
            stamp(k),
            {"a": map_estimate("a", k, start @ path_pose(k, turning))},
            odom_estimate(k, path_pose(k, turning)),
        )
    assert result is not None
    assert result.trace.maps["a"].v_theta == pytest.approx(0.0, abs=1e-9)


def test_jump_leaves_at_the_step_it_appears_trap_stays_out_and_comes_back() -> None:
    driver = Driver(NAMES, PARAMS)
    driver.run(2 * W)
    jump_step = driver.k
    for _ in range(4 * W):
        result = driver.step({"b": offset(driver.k, JUMP)})
        assert result.selected != "b"
        assert "b" not in result.trace.valid
    at_jump = driver.results[jump_step].trace.maps["b"]
    assert at_jump.event is not None and at_jump.event.startswith("alg1:")
    assert driver.results[jump_step - 1].trace.maps["b"].valid
    # The trap: once the jump has left the window, b's v is back at the level of the right maps
    # while its absolute pose is still wrong; it must stay excluded.
    trapped = driver.results[-1].trace.maps
    assert trapped["b"].v is not None and trapped["a"].v is not None
    assert abs(trapped["b"].v - trapped["a"].v) < 1e-9
    assert not trapped["b"].valid
    back = driver.step()
    assert back.trace.maps["b"].valid
    assert back.trace.maps["b"].event is not None
    assert back.trace.maps["b"].event.startswith("alg2:")
    assert back.selected != "b"  # its window still holds the jump back


def test_readmission_needs_agreement_with_every_valid_map() -> None:
    driver = Driver(NAMES, PARAMS)
    driver.run(2 * W)
    driver.step({"c": offset(driver.k, JUMP)})
    assert "c" not in driver.selector.valid

    # b sits 0.15 m from a (both valid); c 0.1 m from a but 0.25 m from b: stays out.
    def shifted(k: int, dx: float) -> Pose2D:
        return Pose2D(path_pose(k).x + dx, path_pose(k).y, path_pose(k).yaw)

    # b sits 0.15 m from a (both valid); c 0.1 m from a but 0.25 m from b: c stays out.
    for _ in range(3):
        result = driver.step({"b": shifted(driver.k, 0.15), "c": shifted(driver.k, -0.1)})
        assert result.trace.valid == ("a", "b")
    result = driver.step({"b": shifted(driver.k, 0.15), "c": shifted(driver.k, 0.05)})
    assert result.trace.valid == ("a", "b", "c")
    assert result.trace.maps["c"].event == "alg2: within e_th of every valid map (max e=0.100 m)"


def test_lost_map_is_excluded_its_pose_ignored_and_its_window_restarts() -> None:
    driver = Driver(NAMES, replace(PARAMS, bridge_gaps=False))
    driver.run(2 * W)
    far = Pose2D(50.0, 50.0, 0.0)
    lost = PoseEstimate(stamp(driver.k), "b", "b", Status.LOST, far, error="no features")
    result = driver.step({"b": lost})
    trace = result.trace.maps["b"]
    assert trace.input is InputState.LOST and not trace.valid
    assert trace.event == "lost: no features"
    assert result.trace.valid == ("a", "c")  # its far pose caused no alg1 exclusion
    for _ in range(3):
        driver.step({"b": PoseEstimate.lost(stamp(driver.k), "b", "b")})
    fills = []
    for _ in range(W):
        result = driver.step()
        fills.append(result.trace.maps["b"].window_fill)
        assert "b" not in result.trace.valid  # not readmitted before its window is full again
    assert fills == list(range(W))
    result = driver.step()
    assert result.trace.maps["b"].window_fill == W
    assert "b" in result.trace.valid


def test_stale_and_absent_maps_count_as_missing() -> None:
    driver = Driver(NAMES, PARAMS)
    driver.run(2 * W)
    k = driver.k
    late = PoseEstimate(stamp(k) - 90_000_000, "a", "a", Status.OK, path_pose(k))
    frozen = map_estimate("b", k, path_pose(k))
    assert driver.step({"a": late, "b": frozen}).trace.maps["a"].valid
    # b's localizer stops producing: the same estimate is 0.1 s old (fine), then 0.2 s and
    # 0.3 s (late: beyond max_age_s 0.15 s, within max_gap_s 0.3 s), then 0.4 s (stale).
    assert driver.step({"b": frozen}).trace.maps["b"].valid
    for _ in range(2):
        maps = driver.step({"b": frozen}).trace.maps
        assert maps["b"].input is InputState.LATE and maps["b"].valid and maps["b"].v is None
    result = driver.step({"b": frozen, "c": None})
    maps = result.trace.maps
    assert maps["a"].input is InputState.OK and maps["a"].valid
    assert maps["b"].input is InputState.STALE and not maps["b"].valid
    assert maps["b"].event is not None and maps["b"].event.startswith("stale: pose 0.400 s old")
    assert maps["c"].input is InputState.ABSENT and not maps["c"].valid
    assert result.selected == "a"


def test_a_late_map_keeps_its_window_and_is_compared_again_at_its_next_fresh_pose() -> None:
    # "b" misses two steps (late frames): it is not compared or selected at them, and at its
    # next pose the difference over the gap fills its window, so its v is the others' again.
    driver = Driver(NAMES, PARAMS)
    driver.run(2 * W)
    frozen = map_estimate("b", driver.k - 1, path_pose(driver.k - 1))
    assert driver.step({"b": frozen, "a": None, "c": None}).selected == "b"  # 0.1 s old
    for _ in range(2):  # 0.2 s and 0.3 s old
        result = driver.step({"b": frozen, "a": None, "c": None})
        assert result.status is SelectionStatus.NO_FRESH_MAP and result.pose is None
        assert result.trace.maps["b"].valid and result.trace.maps["b"].window_fill == W
        assert not result.trace.maps["a"].valid  # absent: gone missing
    result = driver.step({"a": None, "c": None})
    b = result.trace.maps["b"]
    assert result.status is SelectionStatus.SELECTED and result.selected == "b"
    # the chord over the three-step gap is 9 um shorter than the arc the odometry adds up
    assert b.v is not None and b.v < 1e-5


def test_max_gap_at_max_age_keeps_the_stale_rule() -> None:
    params = SelectorParams(window=W, max_age_s=0.15, max_gap_s=0.15)
    driver = Driver(NAMES, params)
    driver.run(2 * W)
    frozen = map_estimate("b", driver.k - 1, path_pose(driver.k - 1))
    assert driver.step({"b": frozen}).trace.maps["b"].valid  # 0.1 s old
    maps = driver.step({"b": frozen}).trace.maps  # 0.2 s old
    assert maps["b"].input is InputState.STALE and not maps["b"].valid


def test_initializing_map_counts_as_missing() -> None:
    driver = Driver(NAMES, PARAMS)
    driver.run(2 * W)
    result = driver.step({"a": map_estimate("a", driver.k, None, Status.INITIALIZING)})
    assert result.trace.maps["a"].input is InputState.INITIALIZING
    assert result.trace.valid == ("b", "c")
    assert (result.trace.maps["a"].event or "").startswith("initializing")


def test_a_late_starter_stays_valid_and_is_compared_once_its_window_is_full() -> None:
    driver = Driver(NAMES, PARAMS)
    late = [driver.step({"a": None}) for _ in range(W + 3)]
    assert all(r.trace.valid == NAMES for r in late)
    assert all(r.trace.maps["a"].pending for r in late)
    assert all(r.selected in ("b", "c") for r in late[W:])
    results = driver.run(W + 1)
    assert results[W - 1].trace.maps["a"].pending
    assert not results[W].trace.maps["a"].pending
    assert results[W].trace.maps["a"].event == (
        "compared: window full, joins through Algorithm 2; "
        "alg2: within e_th of every valid map (max e=0.000 m)"
    )
    assert results[W].trace.valid == NAMES


def test_a_wrong_late_starter_after_the_start_stays_out() -> None:
    driver = Driver(NAMES, PARAMS)
    wrong = Pose2D(15.0, 0.0, 0.0)
    before = [driver.step({"a": None}) for _ in range(2 * W)]
    assert all(r.trace.maps["a"].pending for r in before)
    results = [driver.step({"a": offset(driver.k, wrong)}) for _ in range(W + 2)]
    assert all(r.trace.valid == ("b", "c") for r in results[W:])
    assert all(r.selected in ("b", "c") for r in results)
    event = results[W].trace.maps["a"].event or ""
    assert event.startswith("compared: window full, joins through Algorithm 2; out: e=15.000 m")


@pytest.mark.parametrize(
    ("quorum", "expected"),
    [
        (2, "compared: window full, joins through Algorithm 2; out: e=15.000 m >= e_th to b"),
        (1, "compared: window full; alg1: e=15.000 m"),
    ],
)
def test_a_map_off_from_its_first_pose_that_reports_first_does_not_shut_out_the_others(
    quorum: int, expected: str
) -> None:
    # The wrong map reports first; the right ones, late by two steps, are not shut out by it:
    # with the quorum they start and it fails Algorithm 2, with the paper's start it meets
    # them in Algorithm 1 (and its shaky v loses).
    wrong = Pose2D(15.0, 0.0, 0.0)
    driver = Driver(NAMES, replace(PARAMS, start_quorum=quorum))
    for _ in range(2):
        driver.step({"b": None, "c": None, "a": offset(driver.k, wrong)})
    shaky = Pose2D(0.0, 0.05, 0.0)
    results = [
        driver.step({"a": offset(driver.k, wrong) @ (shaky if driver.k % 2 else Pose2D.identity())})
        for _ in range(W + 3)
    ]
    assert results[-1].trace.valid == ("b", "c")
    assert results[-1].trace.maps["a"].event is None
    # The start waited two steps for b and c (their windows were 8/10 full), then compared.
    assert all(r.status is SelectionStatus.WARMING_UP for r in results[:W])
    assert (results[W].trace.maps["a"].event or "").startswith(expected)


def test_selected_map_lost_hands_over_at_the_same_step() -> None:
    driver = Driver(NAMES, PARAMS)
    results = driver.run(2 * W)
    selected = results[-1].selected
    assert selected is not None
    result = driver.step({selected: PoseEstimate.lost(stamp(driver.k), selected, selected)})
    assert result.ok and result.selected not in (None, selected)


def test_hold_keeps_an_empty_valid_set_until_reset() -> None:
    driver = Driver(NAMES, SelectorParams(window=W, max_age_s=0.15, on_empty=EmptySetPolicy.HOLD))
    driver.run(2 * W)
    result = driver.step(dict.fromkeys(NAMES))
    assert result.status is SelectionStatus.NO_VALID_MAP
    assert result.pose is None and result.selected is None and not result.ok
    # The maps come back and agree, but nobody is readmitted against an empty valid set.
    for result in driver.run(3 * W):
        assert result.status is SelectionStatus.NO_VALID_MAP
        assert result.trace.valid == ()
    driver.selector.reset()
    assert driver.selector.valid == NAMES
    results = driver.run(W + 1)
    assert [r.status for r in results[:W]] == [SelectionStatus.WARMING_UP] * W
    assert results[W].status is SelectionStatus.SELECTED


def test_reinit_after_every_map_went_missing_keeps_the_removed_map_out() -> None:
    driver = Driver(NAMES, replace(PARAMS, bridge_gaps=False))
    driver.run(2 * W)
    assert driver.step({"c": offset(driver.k, JUMP)}).trace.valid == ("a", "b")
    result = driver.step({"a": None, "b": None, "c": offset(driver.k, JUMP)})
    assert result.status is SelectionStatus.NO_VALID_MAP and result.trace.valid == ("a", "b")
    assert (result.trace.maps["a"].event or "").endswith("compared once its window is full")
    # c has a full window and could be selected alone: it stays out (Algorithm 1 removed it).
    results = [driver.step({"c": offset(driver.k, JUMP)}) for _ in range(W + 1)]
    assert [r.status for r in results[: W - 1]] == [SelectionStatus.WARMING_UP] * (W - 1)
    assert all(r.trace.maps["c"].v is not None for r in results)  # v where defined, unselected
    assert results[W].status is SelectionStatus.SELECTED and results[W].selected in ("a", "b")
    assert all(r.trace.valid == ("a", "b") for r in results)


def test_restart_after_every_map_went_missing_is_a_full_new_warm_up() -> None:
    params = SelectorParams(window=W, max_age_s=0.15, on_empty=EmptySetPolicy.RESTART)
    driver = Driver(NAMES, params)
    driver.run(2 * W)
    driver.step({"c": offset(driver.k, JUMP)})
    result = driver.step({"a": None, "b": None, "c": offset(driver.k, JUMP)})
    assert result.status is SelectionStatus.NO_VALID_MAP and result.trace.valid == NAMES
    results = driver.run(W + 1)
    assert [r.status for r in results[:W]] == [SelectionStatus.WARMING_UP] * W
    assert results[W].status is SelectionStatus.SELECTED


def test_missing_odometry_stops_and_restarts_the_warm_up() -> None:
    driver = Driver(NAMES, PARAMS)
    driver.run(2 * W)
    driver.step({"c": offset(driver.k, JUMP)})
    result = driver.step(odom=None)
    assert result.status is SelectionStatus.NO_ODOMETRY and result.pose is None
    assert result.trace.odom_input is InputState.ABSENT
    # 0.2 s old (stamps still ascend): late, but the absent step already restarted the window
    stale = odom_estimate(driver.k - 2, path_pose(driver.k - 2))
    assert driver.step(odom=stale).trace.odom_input is InputState.LATE
    results = [driver.step({"c": offset(driver.k, JUMP)}) for _ in range(W + 1)]
    assert [r.status for r in results[:W]] == [SelectionStatus.WARMING_UP] * W
    assert results[W].status is SelectionStatus.SELECTED
    assert all(r.trace.valid == ("a", "b") for r in results)  # c stays excluded throughout


def test_tie_keeps_the_current_map_else_configuration_order() -> None:
    names = ("a", "b")
    driver = Driver(names, PARAMS)
    # a wobbles by 5 cm (agrees within e_th) during the warm-up: b has the lower v.
    for _ in range(W + 1):
        k = driver.k
        wobble = Pose2D(0.05 * (k % 2), 0.0, 0.0)
        result = driver.step({"a": wobble @ path_pose(k)})
    assert result.selected == "b"
    assert result.trace.valid == names
    results = driver.run(2 * W)
    last = results[-1].trace.maps
    assert last["a"].v == last["b"].v  # exactly tied: the same deltas fill both windows
    assert all(r.selected == "b" for r in results)
    # Without a current pick (fresh selector), a tie goes to configuration order.
    fresh = Driver(names, PARAMS)
    assert fresh.run(W + 1)[-1].selected == "a"


@pytest.mark.parametrize(
    ("names", "message"),
    [((), "at least one map"), (("a", "a"), "listed twice"), (("a", ""), "non-empty")],
)
def test_bad_map_lists(names: tuple[str, ...], message: str) -> None:
    with pytest.raises(InputError, match=message):
        MapSelector(names, PARAMS)


def test_bad_step_inputs_are_rejected_by_name() -> None:
    driver = Driver(NAMES, PARAMS)
    driver.run(3)
    selector = driver.selector
    k = driver.k
    odom = odom_estimate(k, path_pose(k))
    with pytest.raises(InputError, match="unknown map") as info:
        selector.step(stamp(k), {"zz": map_estimate("zz", k, path_pose(k))}, odom)
    assert info.value.field == "zz"
    with pytest.raises(InputError, match="given as map 'a'"):
        selector.step(stamp(k), {"a": map_estimate("b", k, path_pose(k))}, odom)
    with pytest.raises(InputError, match="does not increase"):
        selector.step(stamp(k - 1), {}, odom)
    with pytest.raises(InputError, match="lies after the step"):
        selector.step(stamp(k), {"a": map_estimate("a", k + 1, path_pose(k))}, odom)
    with pytest.raises(InputError, match="runs back"):
        selector.step(stamp(k), {"a": map_estimate("a", k - 2, path_pose(k))}, odom)
    with pytest.raises(InputError, match="non-finite"):
        Pose2D(math.nan, 0.0, 0.0)
    # Rejected steps leave the state untouched: the next good step goes on normally.
    assert driver.step().trace.step == k


def test_disagreeing_maps_with_equal_v_both_stay_valid() -> None:
    # Algorithm 1 flags only the strictly larger v: a map offset from the very start, with the
    # same motion, cannot be told from the right one (the paper assumes a correct start).
    # Positions are exact binary fractions, so both maps' differences are bit-identical.
    selector = MapSelector(("a", "b"), replace(PARAMS, start_quorum=1))
    for k in range(W + 3):
        pose = Pose2D(0.125 * k, 0.0, 0.0)
        shifted = Pose2D(pose.x + 1.0, 0.5, 0.0)
        maps = {"a": map_estimate("a", k, pose), "b": map_estimate("b", k, shifted)}
        result = selector.step(stamp(k), maps, odom_estimate(k, pose))
    last = result.trace.maps
    assert last["a"].v is not None and last["a"].v == last["b"].v
    assert result.trace.valid == ("a", "b")
    assert result.selected == "a"


@pytest.mark.parametrize(
    ("factor", "margin", "removed"),
    [(1.0, 0.0, True), (2.0, 0.0, False), (1.0, 0.01, False), (1.2, 0.0, True)],
)
def test_removal_margin_keeps_maps_whose_v_differs_by_less(
    factor: float, margin: float, removed: bool
) -> None:
    # Map b is offset from the start and a little shakier than a: v_b is about 1.5 v_a.
    params = SelectorParams(
        window=W, max_age_s=0.15, removal_factor=factor, removal_margin=margin, start_quorum=1
    )
    selector = MapSelector(("a", "b"), params)
    result = None
    for k in range(W + 2):
        pose = Pose2D(0.1 * k, 0.0, 0.0)
        a = Pose2D(pose.x, 0.01 if k % 2 else 0.0, 0.0)
        b = Pose2D(pose.x + 1.0, 0.5 + (0.0123 if k % 2 else 0.0), 0.0)
        maps = {"a": map_estimate("a", k, a), "b": map_estimate("b", k, b)}
        result = selector.step(stamp(k), maps, odom_estimate(k, pose))
        if result.ok:
            break
    assert result is not None and result.ok
    v_a, v_b = result.trace.maps["a"].v, result.trace.maps["b"].v
    assert v_a is not None and v_b is not None and 1.3 * v_a < v_b < 1.7 * v_a
    assert ("b" not in result.trace.valid) is removed
    assert result.selected == "a"


def test_a_pose_that_is_not_finite_counts_as_lost_and_never_enters_the_selection() -> None:
    """A plugin can put NaN into a Pose2D past its checks; the selector treats that map as LOST
    (it leaves the valid set, the step does not fail) and selects among the others."""
    driver = Driver(NAMES, PARAMS)
    driver.run(2 * W)
    bad = path_pose(driver.k)
    object.__setattr__(bad, "x", float("nan"))
    result = driver.step({NAMES[0]: map_estimate(NAMES[0], driver.k, bad)})
    trace = result.trace.maps[NAMES[0]]
    assert trace.input is InputState.LOST
    assert NAMES[0] not in result.trace.valid
    assert result.ok and result.selected != NAMES[0]
    assert result.pose is not None and is_finite_pose(result.pose)


def test_a_map_wrong_while_its_window_refills_cannot_win_the_start_after_a_reinit() -> None:
    """Maps a and b come back 2.2 m off (a wrong relocalization that moves with odometry) while
    their windows refill; then the compared maps c and d go missing and the set re-initializes.
    a and b fill their windows first, but only maps within e_th of the last selection carried
    forward with odometry may start the new comparison: nothing is selected (the robot stays
    stopped) until c and d are back, and then a and b must agree with them (Algorithm 2) and
    do not."""
    names = ("a", "b", "c", "d")
    driver = Driver(names, SelectorParams(window=W, max_age_s=0.15))
    driver.run(2 * W)
    wrong = Pose2D(2.2, 0.0, 0.0)

    def off(k: int) -> Pose2D:
        return wrong @ path_pose(k)

    for _ in range(3):  # a and b LOST
        driver.step({"a": None, "b": None})
    for _ in range(3):  # back, 2.2 m off; c and d still compared and selected
        result = driver.step({"a": off(driver.k), "b": off(driver.k)})
        assert result.selected in ("c", "d")
    for _ in range(2 * W):  # c and d missing: the set empties and re-initializes
        result = driver.step({"a": off(driver.k), "b": off(driver.k), "c": None, "d": None})
        assert result.selected is None and result.pose is None
    for _ in range(2 * W):  # c and d back on the true path
        result = driver.step({"a": off(driver.k), "b": off(driver.k)})
        assert result.selected in (None, "c", "d")
    assert result.selected in ("c", "d")
    assert set(result.trace.valid) == {"c", "d"}


def test_after_a_reinit_a_map_near_the_carried_selection_starts_when_the_last_ones_stay_lost() -> (
    None
):
    """c and d were compared until the set emptied, then stay LOST (maps that do not localize
    where the robot now is). a and b had gone missing before; back on the true path, they are
    within e_th of the last selection carried by odometry and start the new comparison."""
    names = ("a", "b", "c", "d")
    driver = Driver(names, SelectorParams(window=W, max_age_s=0.15, bridge_gaps=False))
    driver.run(2 * W)
    for _ in range(3):  # a and b LOST, c and d compared
        assert driver.step({"a": None, "b": None}).selected in ("c", "d")
    result = driver.step({"a": None, "b": None, "c": None, "d": None})
    assert result.status is SelectionStatus.NO_VALID_MAP
    results = [driver.step({"c": None, "d": None}) for _ in range(W + 1)]
    assert all(r.pose is None for r in results[:W])  # the new windows fill: stopped
    assert results[W].selected in ("a", "b")
    event = results[W].trace.maps["a"].event or ""
    assert "to the last selection carried by odometry" in event


def test_after_a_reinit_a_map_back_off_the_carried_selection_cannot_start() -> None:
    """The last compared maps come back from the dropout 2.2 m off (a wrong relocalization):
    they are not within e_th of the last selection carried by odometry, so they do not start
    the new comparison; the maps that come back on the true path do."""
    names = ("a", "b", "c")
    driver = Driver(names, SelectorParams(window=W, max_age_s=0.15))
    driver.run(2 * W)
    wrong = Pose2D(2.2, 0.0, 0.0)
    driver.step({"a": None, "b": None})  # a and b go missing first, c stays compared
    assert driver.step({"a": None, "b": None, "c": None}).status is SelectionStatus.NO_VALID_MAP
    for _ in range(W + 3):  # all back, c 2.2 m off; their windows fill together
        result = driver.step({"c": wrong @ path_pose(driver.k)})
    assert result.selected in ("a", "b")
    assert "c" not in result.trace.valid


def test_a_map_back_from_a_short_gap_near_its_carried_pose_keeps_its_window() -> None:
    driver = Driver(NAMES, PARAMS)
    driver.run(2 * W)
    for _ in range(W // 2):  # the longest gap that may be bridged: w/2 steps
        result = driver.step({"b": None})
        assert "b" not in result.trace.valid
    result = driver.step()
    b = result.trace.maps["b"]
    # the chord over the gap is a little shorter than the arc: 0.1 mm in 0.6 m on this curve
    assert b.window_fill == W and b.v is not None and b.v < 3e-5
    assert b.event is not None and b.event.startswith("back: e=0.000 m < e_th")
    assert "alg2: within e_th of every valid map" in b.event
    assert result.trace.valid == NAMES


def test_a_map_back_from_a_gap_relocalized_elsewhere_restarts_its_window() -> None:
    driver = Driver(NAMES, PARAMS)
    driver.run(2 * W)
    for _ in range(3):
        driver.step({"b": None})
    result = driver.step({"b": offset(driver.k, JUMP)})
    b = result.trace.maps["b"]
    assert b.window_fill == 0 and b.v is None and not b.valid
    assert (
        b.event == "back: e=0.943 m >= e_th to its last pose carried by odometry, window restarts"
    )


def test_a_gap_longer_than_half_the_window_restarts_the_window() -> None:
    driver = Driver(NAMES, PARAMS)
    driver.run(2 * W)
    for _ in range(W // 2 + 1):
        driver.step({"b": None})
    result = driver.step()
    b = result.trace.maps["b"]
    assert b.window_fill == 0 and b.event is None and not b.valid


def test_a_bridged_map_restarts_its_window_when_the_odometry_went_missing_meanwhile() -> None:
    driver = Driver(NAMES, PARAMS)
    driver.run(2 * W)
    driver.step({"b": None})
    driver.step({"b": None}, odom=None)
    result = driver.step()
    b = result.trace.maps["b"]
    assert b.window_fill == 0
    assert b.event == "back: no odometry across the gap, window restarts"


def test_the_start_waits_for_two_agreeing_maps_a_lone_map_is_not_selected() -> None:
    driver = Driver(NAMES, PARAMS)
    # only "a" reports for the first 2w steps: nothing to compare it with
    for _ in range(2 * W):
        result = driver.step({"b": None, "c": None})
        assert result.status is SelectionStatus.WARMING_UP and not result.ok
    wrong = [driver.step({"b": offset(driver.k, JUMP)}) for _ in range(W + 1)]
    last = wrong[-1]
    assert last.status is SelectionStatus.SELECTED
    assert last.selected in ("a", "c") and last.trace.valid == ("a", "c")
    events = {name: m.event for r in wrong for name, m in r.trace.maps.items() if m.event}
    assert events["a"] == events["c"] == "compared: window full, one of 2 agreeing maps"
    assert events["b"].startswith("compared: window full, joins through Algorithm 2; out: e=0.943")


def test_maps_lost_throughout_do_not_hold_the_start_a_silent_one_is_waited_for() -> None:
    """Paper 000's setting: at the start only the own condition's map places the chair, the
    others answer LOST. They can neither confirm nor contradict it, so the quorum is capped at
    the maps that could ("a" starts alone after its window); a map that does not answer at all
    (absent) is still waited for."""

    def lost(name: str, k: int) -> PoseEstimate:
        return PoseEstimate.lost(stamp(k), name, name, "no map points matched")

    driver = Driver(NAMES, PARAMS)
    results = [
        driver.step({"b": lost("b", driver.k), "c": lost("c", driver.k)}) for _ in range(W + 1)
    ]
    assert results[-1].status is SelectionStatus.SELECTED and results[-1].selected == "a"
    assert results[-1].trace.maps["a"].event == "compared: window full"
    # the maps come back later and join through Algorithm 2 as usual
    joined = [driver.step() for _ in range(W + 1)]
    assert joined[-1].trace.valid == NAMES
    waiting = Driver(NAMES, PARAMS)
    held = [waiting.step({"b": lost("b", waiting.k), "c": None}) for _ in range(2 * W)]
    assert all(r.status is SelectionStatus.WARMING_UP for r in held)


def test_the_start_waits_while_two_groups_of_maps_disagree_and_are_as_large() -> None:
    driver = Driver(("a", "b"), PARAMS)
    results = [driver.step({"b": offset(driver.k, JUMP)}) for _ in range(3 * W)]
    assert all(r.status is SelectionStatus.WARMING_UP for r in results)
    assert results[-1].trace.valid == ("a", "b")


def test_start_quorum_1_is_the_papers_start_a_lone_map_is_compared() -> None:
    driver = Driver(NAMES, replace(PARAMS, start_quorum=1))
    results = [driver.step({"b": None, "c": None}) for _ in range(W + 1)]
    assert results[-1].status is SelectionStatus.SELECTED and results[-1].selected == "a"
    assert results[-1].trace.maps["a"].event == "compared: window full"


def test_one_configured_map_starts_alone() -> None:
    driver = Driver(("a",), PARAMS)
    results = driver.run(W + 1)
    assert results[-1].selected == "a"


def test_after_a_dropout_a_map_back_near_the_carried_selection_is_selected_at_once() -> None:
    """Every map goes missing for three steps (a covered camera): the set empties. With
    bridged windows the maps back on the true path are near their own carried poses (windows
    kept) and near the last selection carried by odometry: selected at the first step back,
    instead of after w fresh differences."""
    driver = Driver(NAMES, PARAMS)
    driver.run(2 * W)
    results = [driver.step(dict.fromkeys(NAMES)) for _ in range(3)]
    assert results[0].status is SelectionStatus.NO_VALID_MAP
    back = driver.step({"c": offset(driver.k, JUMP)})
    assert back.status is SelectionStatus.SELECTED and back.selected in ("a", "b")
    assert back.trace.maps["c"].pending  # its window restarted: it joins through Algorithm 2
    assert "to the last selection carried by odometry" in (back.trace.maps["a"].event or "")
    assert "window restarts" in (back.trace.maps["c"].event or "")


def test_the_only_compared_map_back_from_late_frames_relocalized_elsewhere_is_not_selected() -> (
    None
):
    """Streams seed 16: the one compared map is late for two steps (window and place kept) and
    its next pose has jumped 0.94 m. Checked against its last pose carried by odometry, it
    leaves the valid set and restarts its window; with nothing confirmed left nothing is
    selected, and after the re-initialization the jumped map is not near the last selection
    carried by odometry, so it never starts: the chair stays stopped."""
    driver = Driver(("a",), PARAMS)
    driver.run(2 * W)
    frozen = map_estimate("a", driver.k - 1, path_pose(driver.k - 1))
    assert driver.step({"a": frozen}).selected == "a"  # 0.1 s old
    for _ in range(2):  # 0.2 s and 0.3 s old: late
        assert driver.step({"a": frozen}).status is SelectionStatus.NO_FRESH_MAP
    result = driver.step({"a": offset(driver.k, JUMP)})
    a = result.trace.maps["a"]
    assert result.status is SelectionStatus.NO_VALID_MAP and result.pose is None
    assert a.event is not None and a.event.startswith(
        "back: e=0.943 m >= e_th to its last pose carried by odometry, window restarts, "
        "leaves the valid set"
    )
    results = [driver.step({"a": offset(driver.k, JUMP)}) for _ in range(3 * W)]
    assert all(r.pose is None for r in results)


def test_a_compared_map_back_from_late_frames_relocalized_elsewhere_leaves_the_valid_set() -> None:
    driver = Driver(NAMES, PARAMS)
    driver.run(2 * W)
    frozen = map_estimate("b", driver.k - 1, path_pose(driver.k - 1))
    for _ in range(3):  # 0.1 s old, then late twice
        assert driver.step({"b": frozen}).trace.maps["b"].valid
    result = driver.step({"b": offset(driver.k, JUMP)})
    b = result.trace.maps["b"]
    assert result.selected in ("a", "c") and b.window_fill == 0 and not b.valid
    assert b.event is not None and b.event.endswith("window restarts, leaves the valid set")
    assert driver.step().trace.maps["b"].window_fill == 1  # refills, then Algorithm 2


def test_a_map_back_from_late_frames_near_its_carried_pose_says_so() -> None:
    driver = Driver(NAMES, PARAMS)
    driver.run(2 * W)
    frozen = map_estimate("b", driver.k - 1, path_pose(driver.k - 1))
    for _ in range(3):  # 0.1 s old, then late twice
        driver.step({"b": frozen})
    b = driver.step().trace.maps["b"]
    assert b.valid and b.window_fill == W
    assert b.event == "back: e=0.000 m < e_th to its last pose carried by odometry, window kept"


def _removed_c_then_a_and_b_lost(driver: Driver) -> None:
    """c jumps and Algorithm 1 removes it; then a and b go missing for good: the set empties
    and re-initializes with c known to disagree."""
    driver.run(2 * W)
    assert driver.step({"c": offset(driver.k, JUMP)}).trace.valid == ("a", "b")
    result = driver.step({"a": None, "b": None, "c": offset(driver.k, JUMP)})
    assert result.status is SelectionStatus.NO_VALID_MAP


def test_after_a_reinit_a_removed_map_near_the_carried_selection_for_a_window_starts() -> None:
    """Streams seed 13: the map known to disagree is back on the true path while the maps
    compared last stay LOST. Near the last selection carried by odometry at each of w steps, it
    starts the comparison (before, nothing could start: the chair stayed stopped)."""
    driver = Driver(NAMES, PARAMS)
    _removed_c_then_a_and_b_lost(driver)
    results = [driver.step({"a": None, "b": None}) for _ in range(W)]
    assert all(r.pose is None for r in results[: W - 1])
    assert results[W - 1].selected == "c"
    assert (results[W - 1].trace.maps["c"].event or "").startswith(
        "compared: e=0.000 m < e_th to the last selection carried by odometry at each of the "
        f"last {W} steps"
    )


def test_after_a_reinit_a_removed_map_off_the_carried_selection_never_starts() -> None:
    """The same with c still off (the trap), or near the carried selection for fewer than w
    steps in a row: nothing is selected."""
    driver = Driver(NAMES, PARAMS)
    _removed_c_then_a_and_b_lost(driver)
    for k in range(4 * W):
        near = k % W != W - 1  # one step off in every w
        pose = path_pose(driver.k) if near else offset(driver.k, JUMP)
        assert driver.step({"a": None, "b": None, "c": pose}).pose is None


def test_after_a_reinit_the_last_selection_is_not_carried_across_missing_odometry() -> None:
    """The odometry goes missing during the dropout (its frame may have moved): the last
    selection can no longer be carried, so a lone map back on the path does not start; the
    start waits for two agreeing maps, as at the first start."""
    driver = Driver(NAMES, PARAMS)
    driver.run(2 * W)
    assert driver.step(dict.fromkeys(NAMES)).status is SelectionStatus.NO_VALID_MAP
    driver.step(dict.fromkeys(NAMES), odom=None)
    results = [driver.step({"b": None, "c": None}) for _ in range(3 * W)]
    assert all(r.pose is None for r in results)
    results = [driver.step({"c": None}) for _ in range(W + 1)]
    assert results[-1].selected in ("a", "b")
    assert results[-1].trace.maps["b"].event == "compared: window full, one of 2 agreeing maps"


def test_the_only_compared_map_jumping_without_a_gap_is_not_selected() -> None:
    """A lone compared map jumps 0.94 m between two consecutive fresh poses. Algorithm 1 needs
    a pair, so before this check the jump went into v only and the map stayed selected 0.94 m
    off. Checked against its previous pose carried by odometry it leaves the valid set; after
    the re-initialization it starts again only when it is back near the last selection
    carried by odometry."""
    driver = Driver(("a",), PARAMS)
    assert driver.run(2 * W)[-1].selected == "a"
    result = driver.step({"a": offset(driver.k, JUMP)})
    a = result.trace.maps["a"]
    assert result.status is SelectionStatus.NO_VALID_MAP and result.pose is None
    assert a.event is not None and a.event.startswith(
        "jump: e=0.943 m >= e_th to its last pose carried by odometry, leaves the valid set"
    )
    results = [driver.step({"a": offset(driver.k, JUMP)}) for _ in range(3 * W)]
    assert all(r.pose is None for r in results)
    back = driver.step()
    assert back.selected == "a" and back.pose is not None
    assert back.pose.distance_to(path_pose(driver.k - 1)) < 1e-9


def test_a_jumped_map_that_wins_algorithm_1_on_v_is_not_selected() -> None:
    """Of two compared maps, b zigzags 0.15 m about the path (within e_th of a, but a large v)
    and a jumps 0.94 m: the jump adds only about alpha * 0.94 / w to a's v, so Algorithm 1
    removes b, the right map, and a stayed selected 0.94 m off. The jump check takes a out
    after Algorithm 1: nothing is selected, the robot stops."""
    driver = Driver(("a", "b"), PARAMS)

    def zigzag(k: int) -> Pose2D:
        return path_pose(k) @ Pose2D(0.0, 0.15 if k % 2 else -0.15, 0.0)

    for _ in range(2 * W):
        assert driver.step({"b": zigzag(driver.k)}).status is not SelectionStatus.NO_VALID_MAP
    assert driver.results[-1].selected == "a"
    result = driver.step({"a": offset(driver.k, JUMP), "b": zigzag(driver.k)})
    a, b = result.trace.maps["a"], result.trace.maps["b"]
    assert b.event is not None and b.event.startswith("alg1:")  # the paper's rule, on v
    assert a.event is not None and a.event.startswith("jump: e=0.943 m")
    assert result.status is SelectionStatus.NO_VALID_MAP and result.pose is None
    assert b.valid is False and a.pending  # b known to disagree, a not confirmed


def _stop_and_go(k: int) -> Pose2D:
    """The reference path, but standing still at steps 21-23 (in the gap of the test below)."""
    return path_pose(k - min(max(k - 20, 0), 3))


@pytest.mark.parametrize(
    ("kind", "truth"),
    [("bridged", path_pose), ("late", path_pose), ("bridged", _stop_and_go)],
    ids=["bridged", "late", "bridged-stop-and-go"],
)
def test_a_gap_whose_window_was_kept_does_not_raise_v_while_its_slots_leave_the_window(
    kind: str, truth: Callable[[int], Pose2D]
) -> None:
    # "b" is "a" but for a gap from step 20. Its one difference across the gap is spread
    # over the gap's slots as the odometry moved in them; in one slot it would leave the
    # window after the gap's empty slots and overstate b's motion for as many steps (by up to
    # 0.02 in v here); spread evenly it would not follow a stop inside the gap.
    driver = Driver(NAMES, PARAMS)
    frozen = map_estimate("b", 19, truth(19))
    pairs = []
    for k in range(36):
        maps: dict[str, Pose2D | PoseEstimate | None] = {"a": truth(k), "c": truth(k)}
        if kind == "bridged" and 20 <= k < 25:  # missing for w/2 steps
            maps["b"] = None
        elif kind == "late" and 20 <= k < 23:  # 0.1 s old, then late twice
            maps["b"] = frozen
        else:
            maps["b"] = truth(k)
        trace = driver.step(maps, odom=odom_estimate(k, truth(k))).trace
        if k >= 25:
            a, b = trace.maps["a"].v, trace.maps["b"].v
            assert a is not None and b is not None
            pairs.append((a, b))
    # the chord over the gap is a little shorter than the arc the odometry adds up
    assert max(abs(vb - va) for va, vb in pairs) < 3e-5


def test_a_bridged_gap_of_the_right_map_does_not_decide_algorithm_1() -> None:
    # "c" starts 0.15 m ahead of the truth and drifts 5 mm further per step from step 17 (v
    # 0.001 once its window holds the drift), past e_th at step 27. "a" is right, LOST at
    # steps 15-19, back near its carried pose and readmitted by Algorithm 2. At steps 25-29
    # its gap's slots leave the window: held as no motion they would raise its v to 0.004-0.022
    # and Algorithm 1 would remove it at step 27, leaving the wrong map selected.
    driver = Driver(("a", "c"), PARAMS)

    def ahead(k: int) -> Pose2D:
        return path_pose(k) @ Pose2D(0.15 + 0.005 * max(k - 17, 0), 0.0, 0.0)

    for k in range(35):
        result = driver.step({"a": None if 15 <= k < 20 else path_pose(k), "c": ahead(k)})
        if k == 20:
            assert "alg2: within e_th" in (result.trace.maps["a"].event or "")
    removals = [
        (r.trace.step, name, m.event)
        for r in driver.results
        for name, m in r.trace.maps.items()
        if m.event and m.event.startswith("alg1:")
    ]
    assert len(removals) == 1 and removals[0][:2] == (27, "c"), removals
    assert result.trace.valid == ("a",) and result.selected == "a"
