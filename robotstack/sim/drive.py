"""The simulated wheelchair: the Joy Unit simulator peer on a virtual CAN bus, driven along a route.

:class:`PurePursuit` turns the chair's ground-truth pose into (v, omega) towards a point a fixed
distance ahead on the route (a careful human driver). :class:`CanChair` is the host side of a CAN
link to a :class:`~robotstack.drivers.joyunit.JoyUnitSimulator`: it sends command frames encoded
with the profile, steps the simulator (motor lag, acceleration limits, differential-drive
kinematics with seeded wheel-radius error, slip and encoder noise), decodes the feedback into
wheel odometry exactly like the driver does, and shows every frame on the bus to listeners (the
recorder's candump logger).
"""

from __future__ import annotations

from collections.abc import Callable

import can
import numpy as np

from robotstack.clock import NS_PER_S
from robotstack.drivers.joyunit import (
    JoyUnitSimulator,
    Profile,
    ProfileCodec,
    SimNoise,
    WheelFeedback,
    WheelOdometry,
)
from robotstack.drivers.joyunit.virtual import open_virtual_bus, unique_channel
from robotstack.geometry import Pose2D
from robotstack.sim.routes import Route


class PurePursuit:
    """Follows ``route`` for ``distance_m`` of progress at up to ``speed_m_s``, steering at the
    route point ``lookahead_m`` ahead; slows down over the last metre and reports
    :attr:`finished` once within ``goal_tolerance_m`` of the end."""

    def __init__(
        self,
        route: Route,
        *,
        speed_m_s: float,
        distance_m: float | None = None,
        start_m: float = 0.0,
        lookahead_m: float = 0.8,
        max_omega_rad_s: float = 1.0,
        goal_tolerance_m: float = 0.03,
    ) -> None:
        self.route = route
        self.speed_m_s = speed_m_s
        self.lookahead_m = lookahead_m
        self.max_omega_rad_s = max_omega_rad_s
        self.goal_tolerance_m = goal_tolerance_m
        self.start_m = start_m
        self.distance_m = route.length_m if distance_m is None else distance_m
        self.progress_m = 0.0
        self.finished = False

    def _track(self, pose: Pose2D) -> None:
        """Advance :attr:`progress_m` to the route point nearest ``pose`` (searched a little
        behind and ahead of the last one, so a closed route's start does not jump)."""
        window = np.linspace(self.progress_m - 0.3, self.progress_m + 0.6, 46)
        window = window[(window >= 0.0) & (window <= self.distance_m)]
        best = min(
            window,
            key=lambda s: self.route.pose_at(self.start_m + float(s)).distance_to(pose),
        )
        self.progress_m = max(self.progress_m, float(best))

    def command(self, pose: Pose2D) -> tuple[float, float]:
        """(v m/s, omega rad/s) for the chair at ``pose`` (world frame)."""
        self._track(pose)
        remaining = self.distance_m - self.progress_m
        goal = self.route.pose_at(self.start_m + self.distance_m)
        if self.finished or (remaining < 0.5 and goal.relative_to(pose).x < self.goal_tolerance_m):
            self.finished = True
            return 0.0, 0.0
        ahead = min(self.progress_m + self.lookahead_m, self.distance_m)
        target = self.route.pose_at(self.start_m + ahead)
        if ahead >= self.distance_m:  # aim beyond the goal along its heading: arrive straight
            extra = self.lookahead_m - (ahead - self.progress_m)
            tx, ty = target.transform_point(max(extra, 0.0), 0.0)
            target = Pose2D(tx, ty, target.yaw)
        local = target.relative_to(pose)
        distance2 = max(local.x**2 + local.y**2, 1e-6)
        speed = min(self.speed_m_s, max(0.05, 0.8 * remaining))
        omega = speed * 2.0 * local.y / distance2
        omega = max(-self.max_omega_rad_s, min(self.max_omega_rad_s, omega))
        return speed, omega


class CanChair:
    """Host side of a virtual CAN link to a Joy Unit simulator peer (see the module docstring).

    Keyword-only: ``profile``, ``start_pose`` (world frame, the simulator's ground truth starts
    there), ``noise`` (drive imperfections; ``SimNoise.realistic()`` gives ~1-2 % drift),
    ``seed``, ``channel`` (virtual channel; a fresh one by default). Time is the chair's own,
    starting at ``start_ns``; :meth:`advance` moves it."""

    def __init__(
        self,
        *,
        profile: Profile,
        start_pose: Pose2D,
        noise: SimNoise | None = None,
        seed: int = 0,
        channel: str | None = None,
        start_ns: int = 0,
    ) -> None:
        name = channel or unique_channel("robotstack-sim")
        self.profile = profile
        self.codec = ProfileCodec(profile)
        self._host, self._unit, self._tap = (open_virtual_bus(name) for _ in range(3))
        self._host.set_filters(profile.can_filters(profile.host_rx_ids))
        self.simulator = JoyUnitSimulator(
            bus=self._unit,
            profile=profile,
            start_ns=start_ns,
            noise=noise,
            seed=seed,
            initial_pose=start_pose,
        )
        self.odometry = WheelOdometry(
            profile.geometry, max_wheel_speed_m_s=profile.limits.max_wheel_speed_m_s
        )
        self.now_ns = start_ns
        self.listeners: list[Callable[[can.Message], None]] = []
        self.odometry_stamps_ns: list[int] = []
        self.odometry_poses: list[Pose2D] = []
        self._counter = 0

    @property
    def ground_truth(self) -> Pose2D:
        """The chair's true pose (world frame) now."""
        return self.simulator.ground_truth

    def send_command(self, v_m_s: float, omega_rad_s: float) -> None:
        """Send one command frame (stamped now) as the host driver would."""
        self._counter += 1
        msg = self.codec.encode_command(
            v_m_s, omega_rad_s, enable=True, counter=self._counter, stamp_s=self.now_ns / NS_PER_S
        )
        self._host.send(msg)

    def advance(self, now_ns: int) -> None:
        """Step the simulator to ``now_ns``, integrate the feedback it published into odometry,
        and pass every frame seen on the bus to the listeners."""
        self.simulator.step(now_ns)
        self.now_ns = now_ns
        while (msg := self._host.recv(timeout=0)) is not None:
            stamp_ns = round(msg.timestamp * NS_PER_S)
            decoded = self.codec.decode(msg, stamp_ns, stamp_ns)
            if isinstance(decoded, WheelFeedback):
                estimate = self.odometry.update(decoded)
                if estimate.pose is not None and (
                    not self.odometry_stamps_ns or estimate.stamp_ns > self.odometry_stamps_ns[-1]
                ):
                    self.odometry_stamps_ns.append(estimate.stamp_ns)
                    self.odometry_poses.append(estimate.pose)
        while (msg := self._tap.recv(timeout=0)) is not None:
            for listener in self.listeners:
                listener(msg)

    def close(self) -> None:
        """Shut the three buses down."""
        for bus in (self._host, self._unit, self._tap):
            bus.shutdown()


def control_period_ns(profile: Profile) -> int:
    """The command cycle of ``profile`` (ns)."""
    return round(profile.command.cycle_time_s * NS_PER_S)
