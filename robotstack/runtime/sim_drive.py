"""The simulated chair driven round a route by a driver who sees its true pose.

This is how a dataset is recorded (:mod:`robotstack.runtime.sim_record`): a careful human drives
the chair along the route; nothing is localized. The chair is the runtime's own simulated drive
(:func:`~robotstack.runtime.assembly.open_sim_drive`: the Joy Unit simulator peer and the host
driver, with its safety supervisor and velocity smoother, on a python-can ``virtual`` bus), and
the driver is the runtime's waypoint follower
(:class:`~robotstack.control.follower.WaypointFollower`) on the route as a reference line, fed
the simulator's true pose. One cycle is :meth:`RouteDrive.sense` then :meth:`RouteDrive.act`, the
two halves of the control loop's cycle, so a caller can look at the chair (render a frame)
between them; time is a :class:`~robotstack.clock.ManualClock` the caller sets. With ``imu``
the chair carries the simulated IMU (:class:`~robotstack.runtime.imu_feed.SimImuFeed`, as the
runtime's ``[imu] device = "sim"``), stepped in :meth:`RouteDrive.sense` with the true pose.
"""

from __future__ import annotations

import math

import numpy as np

from robotstack.clock import ManualClock
from robotstack.control.follower import FollowerCommand, FollowerParams, WaypointFollower
from robotstack.control.reference_line import ReferenceLine
from robotstack.drivers.joyunit.feedback import WheelFeedback
from robotstack.drivers.joyunit.profile import Profile
from robotstack.drivers.joyunit.simulator import JoyUnitSimulator, SimNoise
from robotstack.drivers.joyunit.virtual import unique_channel
from robotstack.estimate import PoseEstimate
from robotstack.geometry import Pose2D
from robotstack.imu import ImuSample
from robotstack.runtime.assembly import IMU_SEED_OFFSET, Drive, open_sim_drive
from robotstack.runtime.imu_feed import SimImuFeed
from robotstack.sim.imu import ImuNoise, SimImu
from robotstack.sim.routes import Route

#: Spacing (m) of the reference line's vertices along the route.
LINE_SPACING_M = 0.05
#: The driver's target: the point this far (m) ahead along the route.
LOOKAHEAD_M = 0.8
#: The driver's largest yaw rate (rad/s).
MAX_YAW_RATE_RAD_S = 1.0
#: The goal is reached within this distance (m) of the route's end (or past it).
GOAL_TOLERANCE_M = 0.03
#: Over this last stretch (m) the driver slows down, to at least :data:`MIN_SPEED_M_S`.
SLOWDOWN_M = 1.0
MIN_SPEED_M_S = 0.1
#: Wheels slower than this (m/s, true speed) count as stopped.
STOPPED_M_S = 1e-3


def route_line(
    route: Route, distance_m: float, *, spacing_m: float = LINE_SPACING_M
) -> ReferenceLine:
    """The first ``distance_m`` of ``route`` (several laps of a closed one) as a reference line
    (world frame, m), a vertex with the route's heading every ``spacing_m`` or less."""
    count = max(2, math.ceil(distance_m / spacing_m) + 1)
    poses = np.array(
        [route.pose_at(float(s)).as_array() for s in np.linspace(0.0, distance_m, count)]
    )
    return ReferenceLine.from_points(poses[:, :2], poses[:, 2], source=f"route {route.name!r}")


def driver_params(speed_m_s: float) -> FollowerParams:
    """The follower of a driver who keeps ``speed_m_s`` (m/s) through the corners and slows
    down towards the goal: V_θ = θ_D / α with α = L / (2 v) steers like pure pursuit towards
    the point L = :data:`LOOKAHEAD_M` ahead (2 v sin θ_D / L for small θ_D), and θ_h = π never
    halves the speed."""
    return FollowerParams(
        max_speed_m_s=speed_m_s,
        heading_threshold_rad=math.pi,
        alpha_s=LOOKAHEAD_M / (2.0 * speed_m_s),
        lookahead_m=LOOKAHEAD_M,
        max_yaw_rate_rad_s=MAX_YAW_RATE_RAD_S,
        goal_tolerance_m=GOAL_TOLERANCE_M,
        interpolate_target=True,
        slowdown_distance_m=SLOWDOWN_M,
        min_speed_m_s=min(MIN_SPEED_M_S, speed_m_s),
    )


class RouteDrive:
    """The chair (``drive``, with its simulator peer) and the driver (``follower``, world
    frame) on ``clock``; see the module docstring. Open one with :func:`open_route_drive`.

    :attr:`odometry_stamps_ns` / :attr:`odometry_poses`: the driver's wheel odometry
    (odom→base_link, odom = the start pose) at every feedback frame, as the chair computes it;
    :attr:`imu_samples`: the IMU's samples of the last :meth:`sense` (none without ``imu``)."""

    def __init__(
        self,
        *,
        drive: Drive,
        follower: WaypointFollower,
        clock: ManualClock,
        imu: SimImuFeed | None = None,
    ) -> None:
        if drive.simulator is None:
            raise ValueError("a route drive needs the simulator peer")
        self.drive = drive
        self.simulator: JoyUnitSimulator = drive.simulator
        self.follower = follower
        self.clock = clock
        self.period_ns = drive.driver.period_ns
        self.odometry_stamps_ns: list[int] = []
        self.odometry_poses: list[Pose2D] = []
        self.last_command: FollowerCommand | None = None
        self.imu = imu
        self.imu_samples: list[ImuSample] = []
        drive.driver.callbacks.append(self._on_odometry)

    @property
    def ground_truth(self) -> Pose2D:
        """The chair's true pose (world frame) now."""
        return self.simulator.ground_truth

    @property
    def finished(self) -> bool:
        """True once the driver reached the goal and the wheels have stopped."""
        speeds = self.simulator.wheel_speeds_m_s
        return self.follower.goal_reached and max(map(abs, speeds)) < STOPPED_M_S

    def sense(self, now_ns: int) -> None:
        """Time to ``now_ns``; the chair's receive half (simulator stepped, feedback handled),
        then the IMU's samples up to ``now_ns`` (:attr:`imu_samples`)."""
        self.clock.set(now_ns)
        self.drive.sense(now_ns)
        if self.imu is not None:
            self.imu_samples = self.imu.poll(now_ns)

    def act(self, now_ns: int) -> FollowerCommand:
        """The driver's command for the true pose, through the chair's send half (supervisor,
        smoother, command frame) at ``now_ns``."""
        command = self.follower.command(self.ground_truth)
        self.drive.actuate(now_ns, command.v_m_s, command.omega_rad_s)
        self.last_command = command
        return command

    def close(self) -> None:
        """Disable frames, buses shut down (:meth:`Drive.close`)."""
        self.drive.close()

    def _on_odometry(self, _sample: WheelFeedback, estimate: PoseEstimate) -> None:
        stamps = self.odometry_stamps_ns
        if estimate.pose is not None and (not stamps or estimate.stamp_ns > stamps[-1]):
            stamps.append(estimate.stamp_ns)
            self.odometry_poses.append(estimate.pose)


def open_route_drive(
    route: Route,
    *,
    profile: Profile,
    clock: ManualClock,
    speed_m_s: float,
    distance_m: float | None = None,
    noise: SimNoise | None = None,
    seed: int = 0,
    imu: ImuNoise | None = None,
    imu_seed: int | None = None,
) -> RouteDrive:
    """The chair at the start of ``route`` (its time starts at ``clock``'s now), commanded at
    the profile's command cycle, driven for ``distance_m`` (default: the route's length) at up
    to ``speed_m_s``; drive imperfections ``noise`` (none by default; ``SimNoise.realistic()``
    gives 1-2 % odometry drift) drawn from ``seed``; with ``imu`` a simulated IMU with these
    imperfections, its axes along base_link, drawn from ``imu_seed`` (default: ``seed`` plus
    the runtime's offset). Frames keep the simulator's stamps, so a drive is deterministic for a
    seed."""
    distance = route.length_m if distance_m is None else distance_m
    drive = open_sim_drive(
        profile,
        clock,
        channel=unique_channel("robotstack-sim"),
        rate_hz=1.0 / profile.command.cycle_time_s,
        start_pose=route.pose_at(0.0),
        noise=noise,
        seed=seed,
        sender_stamps=True,
    )
    follower = WaypointFollower(route_line(route, distance), driver_params(speed_m_s))
    feed = None
    if imu is not None:
        simulator = drive.simulator
        assert simulator is not None
        sim_imu = SimImu(
            start_ns=clock.now_ns(),
            noise=imu,
            seed=seed + IMU_SEED_OFFSET if imu_seed is None else imu_seed,
        )
        feed = SimImuFeed(sim_imu, lambda: simulator.ground_truth)
    return RouteDrive(drive=drive, follower=follower, clock=clock, imu=feed)
