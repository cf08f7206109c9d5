"""Waypoint follower (paper 001, Section IV): signed heading error, θ_h halving, forward-only
progress, goal stop, and closed-loop runs on a simulated unicycle."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robotstack.control.follower import (
    FollowerCommand,
    FollowerParams,
    FollowerState,
    TargetHeading,
    WaypointFollower,
)
from robotstack.control.reference_line import ReferenceLine
from robotstack.errors import ConfigError
from robotstack.geometry import Pose2D

DT_S = 0.02


def straight(length_m: float = 10.0, step_m: float = 0.5) -> ReferenceLine:
    n = round(length_m / step_m)
    return ReferenceLine.from_points([(i * step_m, 0.0) for i in range(n + 1)])


def arc(radius_m: float, sweep_rad: float, step_m: float = 0.3) -> ReferenceLine:
    """An arc from the origin heading +x, turning left for sweep > 0 and right for sweep < 0."""
    n = max(2, int(abs(radius_m * sweep_rad) / step_m))
    sign = math.copysign(1.0, sweep_rad)
    angles = np.linspace(0.0, abs(sweep_rad), n + 1)
    return ReferenceLine.from_points(
        np.column_stack((radius_m * np.sin(angles), sign * radius_m * (1.0 - np.cos(angles))))
    )


def square_loop(side_m: float = 4.0, step_m: float = 0.4, overlap_m: float = 0.0) -> ReferenceLine:
    """A counter-clockwise square from the origin back to it, then ``overlap_m`` further along
    its first side (the route passes over its own start)."""
    n = round(side_m / step_m)
    corners = [(0.0, 0.0), (side_m, 0.0), (side_m, side_m), (0.0, side_m), (0.0, 0.0)]
    pts: list[tuple[float, float]] = []
    for (x0, y0), (x1, y1) in itertools.pairwise(corners):
        pts.extend((x0 + (x1 - x0) * i / n, y0 + (y1 - y0) * i / n) for i in range(n))
    pts.extend((i * step_m, 0.0) for i in range(round(overlap_m / step_m) + 1))
    return ReferenceLine.from_points(pts)


def step(pose: Pose2D, cmd: FollowerCommand, dt_s: float = DT_S) -> Pose2D:
    """Exact unicycle motion over ``dt_s`` under a constant (v, omega)."""
    v, w = cmd.v_m_s, cmd.omega_rad_s
    if abs(w) < 1e-9:
        return Pose2D(
            pose.x + v * dt_s * math.cos(pose.yaw), pose.y + v * dt_s * math.sin(pose.yaw), pose.yaw
        )
    r = v / w
    yaw1 = pose.yaw + w * dt_s
    return Pose2D(
        pose.x + r * (math.sin(yaw1) - math.sin(pose.yaw)),
        pose.y - r * (math.cos(yaw1) - math.cos(pose.yaw)),
        yaw1,
    )


@dataclass
class Run:
    poses: list[Pose2D] = field(default_factory=list)
    commands: list[FollowerCommand] = field(default_factory=list)

    @property
    def final(self) -> FollowerCommand:
        return self.commands[-1]

    def max_abs_cross_track(self) -> float:
        return max(abs(c.cross_track_error_m or 0.0) for c in self.commands)


def drive(follower: WaypointFollower, start: Pose2D, max_steps: int = 5000) -> Run:
    run = Run()
    pose = start
    for _ in range(max_steps):
        cmd = follower.command(pose)
        run.poses.append(pose)
        run.commands.append(cmd)
        if cmd.state is not FollowerState.FOLLOWING:
            break
        pose = step(pose, cmd)
    return run


def test_on_a_straight_line_it_drives_straight_at_full_speed() -> None:
    follower = WaypointFollower(straight(), FollowerParams(max_speed_m_s=0.6))
    cmd = follower.command(Pose2D(0.0, 0.0, 0.0))
    assert cmd.state is FollowerState.FOLLOWING
    assert cmd.v_m_s == pytest.approx(0.6)
    assert cmd.omega_rad_s == pytest.approx(0.0)
    assert cmd.cross_track_error_m == pytest.approx(0.0)
    assert cmd.progress_index == 0
    assert cmd.target_index == 2  # first keyframe >= 1 m ahead at 0.5 m spacing
    assert cmd.distance_to_target_m == pytest.approx(1.0)


def test_straight_line_closed_loop_converges_and_stops_at_the_goal() -> None:
    params = FollowerParams(max_speed_m_s=0.5, goal_tolerance_m=0.15)
    follower = WaypointFollower(straight(), params)
    run = drive(follower, Pose2D(0.0, 0.4, 0.3))
    assert run.final.state is FollowerState.GOAL_REACHED
    assert run.final.v_m_s == 0.0 and run.final.omega_rad_s == 0.0
    last = run.poses[-1]
    assert math.hypot(last.x - 10.0, last.y) <= 0.15 + 0.5 * DT_S
    # The 0.4 m start offset shrinks: the second half of the line is tracked within 3 cm.
    second_half = [abs(c.cross_track_error_m or 0.0) for c in run.commands if c.progress_m > 5.0]
    assert max(second_half) < 0.03


@pytest.mark.parametrize(("sweep_rad", "sign"), [(math.pi / 2, 1.0), (-math.pi / 2, -1.0)])
def test_turns_both_ways_with_the_right_sign(sweep_rad: float, sign: float) -> None:
    line = arc(3.0, sweep_rad)
    follower = WaypointFollower(line)
    first = follower.command(Pose2D(0.0, 0.0, 0.0))
    assert math.copysign(1.0, first.omega_rad_s) == sign
    assert first.heading_error_rad is not None and first.heading_error_rad * sign > 0
    run = drive(WaypointFollower(line), Pose2D(0.0, 0.0, 0.0))
    assert run.final.state is FollowerState.GOAL_REACHED
    assert run.max_abs_cross_track() < 0.1
    omegas = [c.omega_rad_s for c in run.commands if c.state is FollowerState.FOLLOWING]
    assert sum(1 for w in omegas if w * sign > 0) > 0.9 * len(omegas)


def test_heading_error_is_signed_and_wrapped_across_pi() -> None:
    # Line heading -x (yaw pi); robot heading just past pi on either side.
    line = ReferenceLine.from_points([(0.0, 0.0), (-1.0, 0.0), (-2.0, 0.0)])
    params = FollowerParams(target_heading=TargetHeading.KEYFRAME, max_yaw_rate_rad_s=10.0)
    cmd_ccw = WaypointFollower(line, params).command(Pose2D(0.0, 0.0, math.pi - 0.1))
    cmd_cw = WaypointFollower(line, params).command(Pose2D(0.0, 0.0, -math.pi + 0.1))
    assert cmd_ccw.heading_error_rad == pytest.approx(0.1)
    assert cmd_cw.heading_error_rad == pytest.approx(-0.1)
    assert cmd_ccw.omega_rad_s > 0 > cmd_cw.omega_rad_s


def test_robot_left_of_the_line_steers_right_in_bearing_mode() -> None:
    follower = WaypointFollower(straight())
    cmd = follower.command(Pose2D(0.0, 0.3, 0.0))
    assert cmd.cross_track_error_m == pytest.approx(0.3)
    assert cmd.omega_rad_s < 0
    assert cmd.heading_error_rad == pytest.approx(math.atan2(-0.3, 1.0))


def test_keyframe_mode_aims_at_the_keyframe_yaw() -> None:
    yaws = [0.0, 0.0, 0.4, 0.4]
    line = ReferenceLine.from_points([(0, 0), (0.5, 0), (1.0, 0), (1.5, 0)], yaws)
    keyframe = WaypointFollower(line, FollowerParams(target_heading=TargetHeading.KEYFRAME))
    bearing = WaypointFollower(line, FollowerParams(target_heading=TargetHeading.BEARING))
    pose = Pose2D(0.0, 0.3, 0.0)
    assert keyframe.command(pose).heading_error_rad == pytest.approx(0.4)
    assert bearing.command(pose).heading_error_rad == pytest.approx(math.atan2(-0.3, 1.0))


def test_heading_threshold_halves_the_speed() -> None:
    line = straight()
    params = FollowerParams(
        max_speed_m_s=0.8, heading_threshold_rad=0.3, target_heading=TargetHeading.KEYFRAME
    )
    within = WaypointFollower(line, params).command(Pose2D(0.0, 0.0, -0.29))
    beyond = WaypointFollower(line, params).command(Pose2D(0.0, 0.0, 0.31))
    assert within.v_m_s == pytest.approx(0.8)
    assert beyond.v_m_s == pytest.approx(0.4)


def test_yaw_rate_is_theta_over_alpha_and_clamped() -> None:
    line = straight()
    params = FollowerParams(alpha_s=2.0, max_yaw_rate_rad_s=0.3, target_heading="keyframe")
    small = WaypointFollower(line, params).command(Pose2D(0.0, 0.0, -0.2))
    large = WaypointFollower(line, params).command(Pose2D(0.0, 0.0, 1.5))
    assert small.omega_rad_s == pytest.approx(0.1)
    assert large.omega_rad_s == pytest.approx(-0.3)


def test_loop_route_passing_its_start_completes_the_whole_loop() -> None:
    line = square_loop()
    follower = WaypointFollower(line, FollowerParams(max_speed_m_s=0.5, lookahead_m=0.8))
    first = follower.command(Pose2D(0.0, 0.0, 0.0))
    # At the start the robot is also at the last keyframe: that is not the goal.
    assert first.state is FollowerState.FOLLOWING
    assert first.progress_index == 0
    run = drive(follower, Pose2D(0.0, 0.0, 0.0))
    assert run.final.state is FollowerState.GOAL_REACHED
    assert run.final.progress_m > line.length_m - 0.5
    progress = [c.progress_m for c in run.commands]
    assert all(b >= a for a, b in itertools.pairwise(progress))
    # It went all the way round: the far corner was passed.
    assert max(p.x + p.y for p in run.poses) > 7.0
    assert run.max_abs_cross_track() < 0.4


def test_loop_route_over_its_own_start_drives_the_overlap_not_a_second_lap() -> None:
    line = square_loop(overlap_m=2.0)
    run = drive(WaypointFollower(line), Pose2D(0.0, 0.0, 0.0))
    assert run.final.state is FollowerState.GOAL_REACHED
    last = run.poses[-1]
    assert math.hypot(last.x - 2.0, last.y) <= 0.25
    # One lap and the overlap (18 m along the line, less where corners are cut), not two laps.
    driven_m = sum(c.v_m_s * DT_S for c in run.commands)
    assert 15.0 < driven_m < 19.0


def test_on_the_overlap_progress_stays_on_the_second_pass() -> None:
    line = square_loop(overlap_m=2.0)
    follower = WaypointFollower(line)
    start = len(line) - 4  # on the overlap, 1.2 m before the end, at (0.8, 0)
    follower.reset(start_index=start)
    cmd = follower.command(Pose2D(1.0, 0.02, 0.0))
    assert cmd.progress_index >= start
    assert cmd.progress_m == pytest.approx(line.length_m - 1.0, abs=0.03)
    assert cmd.state is FollowerState.FOLLOWING


def test_progress_only_moves_forward() -> None:
    follower = WaypointFollower(straight())
    for x in (1.0, 2.5, 4.0):
        follower.command(Pose2D(x, 0.0, 0.0))
        assert follower.progress_m == pytest.approx(x)
    back = follower.command(Pose2D(3.5, 0.0, 0.0))
    assert back.state is FollowerState.FOLLOWING
    assert back.progress_m == pytest.approx(4.0)
    assert back.progress_index == 8
    assert back.cross_track_error_m == pytest.approx(0.5)  # distance to the progress point
    far_back = follower.command(Pose2D(1.0, 0.0, 0.0))
    assert far_back.state is FollowerState.OFF_ROUTE
    assert far_back.progress_m == pytest.approx(4.0)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(-1.0, 11.0), st.floats(-0.9, 0.9), st.floats(-math.pi, math.pi)),
        min_size=1,
        max_size=30,
    )
)
def test_progress_is_monotone_for_any_pose_sequence(
    poses: list[tuple[float, float, float]],
) -> None:
    follower = WaypointFollower(straight())
    last = follower.progress_m
    for x, y, yaw in poses:
        cmd = follower.command(Pose2D(x, y, yaw))
        assert cmd.progress_m >= last
        assert abs(cmd.omega_rad_s) <= follower.params.max_yaw_rate_rad_s
        assert 0.0 <= cmd.v_m_s <= follower.params.max_speed_m_s
        last = cmd.progress_m


def test_goal_stop_is_latched_until_reset() -> None:
    follower = WaypointFollower(straight(4.0))
    follower.reset(start_index=6)  # s = 3 m
    cmd = follower.command(Pose2D(3.9, 0.05, 0.0))
    assert cmd.state is FollowerState.GOAL_REACHED
    assert (cmd.v_m_s, cmd.omega_rad_s) == (0.0, 0.0)
    # Drifting away again does not restart motion.
    later = follower.command(Pose2D(3.5, 0.0, 0.0))
    assert later.state is FollowerState.GOAL_REACHED
    assert later.v_m_s == 0.0
    follower.reset()
    assert follower.command(Pose2D(0.0, 0.0, 0.0)).state is FollowerState.FOLLOWING


def test_overshooting_the_end_counts_as_goal() -> None:
    follower = WaypointFollower(straight(4.0), FollowerParams(goal_tolerance_m=0.1))
    follower.reset(start_index=7)
    assert follower.command(Pose2D(4.3, 0.15, 0.0)).state is FollowerState.GOAL_REACHED


def test_slows_down_approaching_the_goal() -> None:
    params = FollowerParams(max_speed_m_s=0.6, slowdown_distance_m=2.0, min_speed_m_s=0.1)
    follower = WaypointFollower(straight(10.0), params)
    follower.reset(start_index=16)  # s = 8 m, 2 m left
    speeds = []
    for x in (8.0, 8.5, 9.0, 9.5, 9.7):
        speeds.append(follower.command(Pose2D(x, 0.0, 0.0)).v_m_s)
    assert speeds[0] == pytest.approx(0.6)
    assert speeds[2] == pytest.approx(0.3)
    assert all(b < a for a, b in itertools.pairwise(speeds))
    assert speeds[-1] >= 0.1
    no_slowdown = WaypointFollower(straight(10.0), FollowerParams(slowdown_distance_m=0.0))
    no_slowdown.reset(start_index=18)
    assert no_slowdown.command(Pose2D(9.5, 0.0, 0.0)).v_m_s == pytest.approx(0.5)


def test_no_pose_means_zero_command_and_keeps_progress() -> None:
    follower = WaypointFollower(straight())
    follower.command(Pose2D(1.0, 0.0, 0.0))
    cmd = follower.command(None)
    assert cmd.state is FollowerState.NO_LOCALIZATION
    assert (cmd.v_m_s, cmd.omega_rad_s) == (0.0, 0.0)
    assert cmd.cross_track_error_m is None
    assert cmd.progress_m == pytest.approx(1.0)
    assert follower.command(Pose2D(1.1, 0.0, 0.0)).state is FollowerState.FOLLOWING


def test_far_from_the_line_stops_off_route() -> None:
    follower = WaypointFollower(straight(), FollowerParams(max_cross_track_m=0.5))
    cmd = follower.command(Pose2D(1.0, -0.7, 0.0))
    assert cmd.state is FollowerState.OFF_ROUTE
    assert (cmd.v_m_s, cmd.omega_rad_s) == (0.0, 0.0)
    assert cmd.cross_track_error_m == pytest.approx(-0.7)


def test_off_route_does_not_advance_progress() -> None:
    """A robot far from the line (or placed mid-route without ``start_index``) stops, and the
    progress does not walk along the line towards it."""
    follower = WaypointFollower(straight(), FollowerParams(max_cross_track_m=0.5))
    for _ in range(5):
        cmd = follower.command(Pose2D(6.0, 0.0, 0.0))
        assert cmd.state is FollowerState.OFF_ROUTE
    assert follower.progress_m == 0.0
    follower.reset(start_index=12)  # s = 6 m: the operator says where the run starts
    assert follower.command(Pose2D(6.0, 0.0, 0.0)).state is FollowerState.FOLLOWING


def test_map_switch_offset_does_not_jump_progress_or_command() -> None:
    """Two aligned maps disagree by a few centimetres and a degree: switching between them
    mid-route leaves progress where it was and moves the command only a little."""
    line = arc(4.0, math.pi / 2)
    follower = WaypointFollower(line)
    run = drive(follower, Pose2D(0.0, 0.0, 0.0), max_steps=300)
    pose = run.poses[-1]
    before = follower.command(pose)
    for dx, dy, dyaw in [(-0.05, 0.03, 0.017), (0.04, -0.05, -0.017), (-0.08, 0.0, 0.0)]:
        switched = follower.command(Pose2D(pose.x + dx, pose.y + dy, pose.yaw + dyaw))
        assert switched.state is FollowerState.FOLLOWING
        assert switched.progress_m >= before.progress_m
        assert switched.progress_index >= before.progress_index
        assert abs(switched.omega_rad_s - before.omega_rad_s) < 0.12
        assert switched.v_m_s == pytest.approx(before.v_m_s)


@pytest.mark.parametrize(
    ("kwargs", "field_name"),
    [
        ({"max_speed_m_s": 0.0}, "max_speed_m_s"),
        ({"alpha_s": -1.0}, "alpha_s"),
        ({"lookahead_m": math.nan}, "lookahead_m"),
        ({"heading_threshold_rad": 4.0}, "heading_threshold_rad"),
        ({"min_speed_m_s": 0.9}, "min_speed_m_s"),
        ({"slowdown_distance_m": -0.1}, "slowdown_distance_m"),
        ({"target_heading": "north"}, "target_heading"),
    ],
)
def test_bad_params_name_the_field(kwargs: dict[str, object], field_name: str) -> None:
    with pytest.raises(ConfigError) as info:
        FollowerParams(**kwargs)  # type: ignore[arg-type]
    assert info.value.field == field_name


def test_reset_rejects_an_index_off_the_line() -> None:
    with pytest.raises(ConfigError, match="start index 99"):
        WaypointFollower(straight()).reset(start_index=99)
