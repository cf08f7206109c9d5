"""Forming synchronous steps from asynchronous estimate streams."""

from __future__ import annotations

import math

import pytest

from robotstack.errors import InputError
from robotstack.estimate import PoseEstimate, Status
from robotstack.geometry import Pose2D
from robotstack.selection.steps import EstimateBuffer, StepPolicy, form_steps
from robotstack.tum import Trajectory

MS = 1_000_000
MAX_AGE = 150 * MS


def ok(stamp_ns: int, x: float, yaw: float = 0.0, source: str = "a") -> PoseEstimate:
    return PoseEstimate(stamp_ns, source, "a", Status.OK, Pose2D(x, 0.0, yaw))


def test_latest_takes_the_newest_estimate_at_or_before_the_step() -> None:
    buf = EstimateBuffer("a", [ok(0, 0.0), ok(100 * MS, 1.0), ok(200 * MS, 2.0)])
    assert buf.sample(150 * MS, StepPolicy.LATEST, MAX_AGE) == ok(100 * MS, 1.0)
    assert buf.sample(200 * MS, StepPolicy.LATEST, MAX_AGE) == ok(200 * MS, 2.0)
    assert buf.sample(-1, StepPolicy.LATEST, MAX_AGE) is None


def test_interpolation_between_bracketing_poses_wraps_yaw() -> None:
    buf = EstimateBuffer("a", [ok(0, 0.0, math.pi - 0.1), ok(100 * MS, 1.0, -math.pi + 0.1)])
    mid = buf.sample(25 * MS, StepPolicy.INTERPOLATE, MAX_AGE)
    assert mid is not None and mid.pose is not None and mid.stamp_ns == 25 * MS
    assert mid.pose.x == pytest.approx(0.25)
    assert mid.pose.yaw == pytest.approx(math.pi - 0.05)


def test_interpolation_falls_back_to_latest_across_gaps_and_lost_brackets() -> None:
    lost = PoseEstimate.lost(100 * MS, "a", "a", error="tracking lost")
    buf = EstimateBuffer("a", [ok(0, 0.0), lost, ok(500 * MS, 5.0)])
    assert buf.sample(50 * MS, StepPolicy.INTERPOLATE, MAX_AGE) == ok(0, 0.0)
    assert buf.sample(300 * MS, StepPolicy.INTERPOLATE, MAX_AGE) == lost
    gap = EstimateBuffer("a", [ok(0, 0.0), ok(400 * MS, 4.0)])
    assert gap.sample(200 * MS, StepPolicy.INTERPOLATE, MAX_AGE) == ok(0, 0.0)
    assert gap.sample(500 * MS, StepPolicy.INTERPOLATE, MAX_AGE) == ok(400 * MS, 4.0)


def test_append_rejects_non_increasing_stamps_and_foreign_sources() -> None:
    buf = EstimateBuffer("a", [ok(100 * MS, 1.0)])
    with pytest.raises(InputError, match="does not increase"):
        buf.append(ok(100 * MS, 1.0))
    with pytest.raises(InputError, match="appended to the stream"):
        buf.append(ok(200 * MS, 1.0, source="b"))
    assert len(buf) == 1


def test_discard_before_keeps_what_later_steps_need() -> None:
    buf = EstimateBuffer("a", [ok(k * 100 * MS, float(k)) for k in range(5)])
    buf.discard_before(250 * MS)
    assert len(buf) == 3
    assert buf.sample(250 * MS, StepPolicy.INTERPOLATE, MAX_AGE) is not None


def test_from_trajectory_and_form_steps() -> None:
    traj = Trajectory.from_poses2d([0, 100 * MS], [Pose2D(0, 0, 0), Pose2D(1, 0, 0)])
    maps = {"a": EstimateBuffer.from_trajectory(traj, source="a", frame="a")}
    odom = EstimateBuffer.from_trajectory(traj, source="odometry", frame="odom")
    steps = list(
        form_steps(
            [-10, 50 * MS], odom=odom, maps=maps, policy=StepPolicy.INTERPOLATE, max_age_ns=MAX_AGE
        )
    )
    assert steps[0].maps == {} and steps[0].odom is None
    assert steps[1].maps["a"].pose == Pose2D(0.5, 0.0, 0.0)
    assert steps[1].odom is not None and steps[1].odom.frame == "odom"


def test_no_interpolation_across_a_jump_against_the_odometry() -> None:
    # The map's poses 100 ms apart are 1.0 m apart; the odometry moved 0.1 m: a relocalization
    # jump of 0.9 m (seed 15 of the realistic streams selected a pose halfway along one).
    jumped = EstimateBuffer("a", [ok(0, 0.0), ok(100 * MS, 1.0)])
    odom = EstimateBuffer(
        "odometry", [ok(k * 50 * MS, 0.05 * k, source="odometry") for k in range(3)]
    )
    assert jumped.sample(50 * MS, StepPolicy.INTERPOLATE, MAX_AGE) == ok(50 * MS, 0.5)
    assert jumped.sample(
        50 * MS, StepPolicy.INTERPOLATE, MAX_AGE, reference=odom, jump_m=0.2
    ) == ok(0, 0.0)
    # A bracket that moves as the odometry does is interpolated.
    smooth = EstimateBuffer("a", [ok(0, 3.0), ok(100 * MS, 3.1)])
    mid = smooth.sample(50 * MS, StepPolicy.INTERPOLATE, MAX_AGE, reference=odom, jump_m=0.2)
    assert mid is not None and mid.stamp_ns == 50 * MS and mid.pose is not None
    assert mid.pose.x == pytest.approx(3.05)
    # Where the odometry does not reach the bracket the jump cannot be ruled out: no pose between.
    short = EstimateBuffer("odometry", [ok(0, 0.0, source="odometry")])
    assert smooth.sample(
        50 * MS, StepPolicy.INTERPOLATE, MAX_AGE, reference=short, jump_m=0.2
    ) == ok(0, 3.0)
    steps = list(
        form_steps(
            [50 * MS],
            odom=odom,
            maps={"a": jumped},
            policy=StepPolicy.INTERPOLATE,
            max_age_ns=MAX_AGE,
            jump_m=0.2,
        )
    )
    assert steps[0].maps["a"] == ok(0, 0.0)
