"""Property tests of the selector (hypothesis)."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st
from selection_helpers import map_estimate, odom_estimate, stamp

from robotstack.estimate import PoseEstimate
from robotstack.geometry import Pose2D
from robotstack.selection import InputState, MapSelector, SelectionStatus, SelectorParams

W = 8
PARAMS = SelectorParams(window=W, max_age_s=0.15)
NAMES = ("m1", "m2", "m3", "m4")

motion = st.tuples(st.floats(-0.2, 0.3), st.floats(-0.05, 0.05), st.floats(-0.3, 0.3)).map(
    lambda t: Pose2D(*t)
)
paths = st.lists(motion, min_size=W + 2, max_size=3 * W)
frames = st.tuples(st.floats(-100, 100), st.floats(-100, 100), st.floats(-math.pi, math.pi)).map(
    lambda t: Pose2D(*t)
)


def integrate(steps: list[Pose2D]) -> list[Pose2D]:
    poses = [Pose2D.identity()]
    for step in steps:
        poses.append(poses[-1] @ step)
    return poses


@settings(max_examples=60, deadline=None)
@given(
    paths,
    st.lists(
        st.tuples(st.floats(0.0, 0.099), st.floats(-math.pi, math.pi)).map(
            lambda rd: (rd[0] * math.cos(rd[1]), rd[0] * math.sin(rd[1]))
        ),
        min_size=4,
        max_size=4,
    ),
)
def test_maps_agreeing_with_odometry_all_stay_valid(
    steps: list[Pose2D], shifts: list[tuple[float, float]]
) -> None:
    # Each map sees the true path through a constant shift shorter than e_th / 2: pairwise
    # e < e_th, and the relative motion equals the odometry's.
    truth = integrate(steps)
    selector = MapSelector(NAMES, PARAMS)
    for k, pose in enumerate(truth):
        maps = {
            n: map_estimate(n, k, Pose2D(pose.x + dx, pose.y + dy, pose.yaw))
            for n, (dx, dy) in zip(NAMES, shifts, strict=True)
        }
        result = selector.step(stamp(k), maps, odom_estimate(k, pose))
        assert result.trace.valid == NAMES
        assert result.ok == (k >= W)


@settings(max_examples=60, deadline=None)
@given(paths, frames)
def test_rotating_a_maps_frame_does_not_change_its_indicators(
    steps: list[Pose2D], frame: Pose2D
) -> None:
    truth = integrate(steps)
    plain, moved = MapSelector(["m"], PARAMS), MapSelector(["m"], PARAMS)
    for k, pose in enumerate(truth):
        odom = odom_estimate(k, pose)
        a = plain.step(stamp(k), {"m": map_estimate("m", k, pose)}, odom).trace.maps["m"]
        b = moved.step(stamp(k), {"m": map_estimate("m", k, frame @ pose)}, odom).trace.maps["m"]
        assert (a.v_d is None) == (b.v_d is None)
        if a.v_d is not None and b.v_d is not None and a.v_theta is not None:
            assert math.isclose(a.v_d, b.v_d, abs_tol=1e-9)
            assert b.v_theta is not None and math.isclose(a.v_theta, b.v_theta, abs_tol=1e-9)


@settings(max_examples=60, deadline=None)
@given(
    paths,
    st.integers(0, 2 * W),
    st.floats(0.3, 5.0),
    st.floats(-math.pi, math.pi),
)
def test_a_jump_leaves_the_valid_set_at_the_step_it_appears(
    steps: list[Pose2D], after: int, size: float, direction: float
) -> None:
    truth = integrate(steps + [Pose2D(0.1, 0.0, 0.0)] * (W + 2 * W + 1))
    jump_step = W + after
    jump = Pose2D(size * math.cos(direction), size * math.sin(direction), 0.0)
    selector = MapSelector(NAMES, PARAMS)
    for k, pose in enumerate(truth):
        maps = {n: map_estimate(n, k, pose) for n in NAMES}
        if k >= jump_step:
            maps["m3"] = map_estimate("m3", k, jump @ pose)
        result = selector.step(stamp(k), maps, odom_estimate(k, pose))
        assert ("m3" in result.trace.valid) == (k < jump_step)
        if k >= W:
            assert result.ok and result.selected != "m3"


inputs = st.sampled_from(["ok", "ok", "ok", "lost", "absent", "jump"])


@settings(max_examples=80, deadline=None)
@given(st.lists(st.tuples(inputs, inputs, inputs, inputs), min_size=1, max_size=6 * W))
def test_any_pattern_of_missing_maps_never_selects_a_missing_or_excluded_map(
    pattern: list[tuple[str, str, str, str]],
) -> None:
    selector = MapSelector(NAMES, PARAMS)
    pose = Pose2D.identity()
    for k, kinds in enumerate(pattern):
        pose = pose @ Pose2D(0.1, 0.0, 0.02)
        maps: dict[str, PoseEstimate] = {}
        for name, kind in zip(NAMES, kinds, strict=True):
            if kind == "ok":
                maps[name] = map_estimate(name, k, pose)
            elif kind == "jump":
                maps[name] = map_estimate(name, k, Pose2D(pose.x + 1.0, pose.y, pose.yaw))
            elif kind == "lost":
                maps[name] = PoseEstimate.lost(stamp(k), name, name)
        result = selector.step(stamp(k), maps, odom_estimate(k, pose))
        trace = result.trace
        for m in trace.maps.values():
            if m.input is not InputState.OK:
                assert not m.valid or m.pending  # only a map not compared yet stays valid
        if result.ok:
            assert result.selected in trace.valid
            assert trace.maps[result.selected].input is InputState.OK
            assert not trace.maps[result.selected].pending
            assert all(
                trace.maps[n].v is not None for n in trace.valid if not trace.maps[n].pending
            )
        else:
            assert result.pose is None
        if not trace.valid:
            assert result.status in (SelectionStatus.NO_VALID_MAP, SelectionStatus.NO_ODOMETRY)
