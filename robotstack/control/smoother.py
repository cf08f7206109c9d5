"""Jerk-limited velocity smoothing of body commands (v, omega) with ruckig.

ruckig's velocity interface plans a jerk-limited path from the current (velocity, acceleration)
to a target velocity but does not enforce ``max_velocity``, so targets are clamped here first: to
the forward/reverse speed and yaw-rate limits and to the coupled wheel limit
``|v| + |omega| * track / 2 <= max_wheel_speed`` (scaling both together, which keeps the turning
radius). Phase synchronization keeps v/omega proportional during a ramp where ruckig can. A fault
stop uses a harder (``stop_*``) profile. Any ruckig failure means: stop with the hard profile,
never raise.

Each :meth:`VelocitySmoother.step` replans from the current state and samples the plan ``dt``
later, so an irregular control period is handled exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ruckig import (
    ControlInterface,
    InputParameter,
    Result,
    Ruckig,
    RuckigError,
    Synchronization,
    Trajectory,
)

from robotstack.motion_limits import MotionLimits
from robotstack.ranges import POSITIVE, check_fields


@dataclass(frozen=True, slots=True)
class VelocityState:
    """Smoothed command: body velocities (m/s, rad/s) and their accelerations (m/s², rad/s²)."""

    v_m_s: float = 0.0
    omega_rad_s: float = 0.0
    accel_m_s2: float = 0.0
    angular_accel_rad_s2: float = 0.0

    @property
    def is_stopped(self) -> bool:
        """True at (numerically) zero velocity and acceleration."""
        return (
            abs(self.v_m_s) < 1e-6
            and abs(self.omega_rad_s) < 1e-6
            and abs(self.accel_m_s2) < 1e-6
            and abs(self.angular_accel_rad_s2) < 1e-6
        )


class VelocitySmoother:
    """Smooths (v, omega) targets under :class:`~robotstack.motion_limits.MotionLimits` on a
    drive whose wheel contact points are ``track_m`` (m, > 0) apart (the track of the coupled
    wheel-speed limit); see the module docstring. A track that is not a finite number > 0 is a
    :class:`~robotstack.errors.ConfigError`."""

    def __init__(self, limits: MotionLimits, *, track_m: float) -> None:
        self.limits = limits
        self.track_m = track_m
        check_fields(self, {"track_m": POSITIVE})
        self._otg = Ruckig(2)
        self._trajectory = Trajectory(2)
        self._input = InputParameter(2)
        self._input.control_interface = ControlInterface.Velocity
        self._input.synchronization = Synchronization.Phase
        self._state = VelocityState()
        self.failures = 0
        self.last_error: str | None = None

    @property
    def state(self) -> VelocityState:
        """The last smoothed command."""
        return self._state

    def reset(self, state: VelocityState | None = None) -> None:
        """Start again from ``state`` (rest by default)."""
        self._state = state or VelocityState()

    def clamp(self, v_m_s: float, omega_rad_s: float) -> tuple[float, float]:
        """The nearest allowed target: speed and yaw-rate limits, then the coupled wheel limit
        (both scaled by one factor, so the turning radius is kept). Non-finite → (0, 0)."""
        if not (math.isfinite(v_m_s) and math.isfinite(omega_rad_s)):
            return (0.0, 0.0)
        limits = self.limits
        scale = 1.0
        if v_m_s > limits.max_forward_m_s:
            scale = min(scale, limits.max_forward_m_s / v_m_s)
        if v_m_s < -limits.max_reverse_m_s:
            scale = min(scale, limits.max_reverse_m_s / -v_m_s)
        if abs(omega_rad_s) > limits.max_yaw_rate_rad_s:
            scale = min(scale, limits.max_yaw_rate_rad_s / abs(omega_rad_s))
        wheel = abs(v_m_s) + abs(omega_rad_s) * self.track_m / 2.0
        if wheel > limits.max_wheel_speed_m_s:
            scale = min(scale, limits.max_wheel_speed_m_s / wheel)
        return (v_m_s * scale, omega_rad_s * scale)

    def step(
        self, target_v_m_s: float, target_omega_rad_s: float, dt_s: float, *, hard: bool = False
    ) -> VelocityState:
        """Advance ``dt_s`` seconds towards the (clamped) target; ``hard`` uses the stop profile.

        Returns the new state. A ruckig failure is counted in :attr:`failures`, kept in
        :attr:`last_error`, and answered with a hard stop.
        """
        if not (math.isfinite(dt_s) and dt_s > 0):
            return self._state
        target = self.clamp(target_v_m_s, target_omega_rad_s)
        try:
            self._state = self._plan(target, dt_s, hard=hard)
        except (RuckigError, RuntimeError, ValueError) as exc:
            self.failures += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            self._state = self._emergency(dt_s)
        return self._state

    def _plan(self, target: tuple[float, float], dt_s: float, *, hard: bool) -> VelocityState:
        limits = self.limits
        inp = self._input
        state = self._state
        inp.current_position = [0.0, 0.0]
        inp.current_velocity = [state.v_m_s, state.omega_rad_s]
        inp.current_acceleration = [state.accel_m_s2, state.angular_accel_rad_s2]
        inp.target_velocity = list(target)
        inp.target_acceleration = [0.0, 0.0]
        inp.max_velocity = [limits.max_wheel_speed_m_s, limits.max_yaw_rate_rad_s]
        stop_accel = (limits.stop_linear_accel_m_s2, limits.stop_angular_accel_rad_s2)
        stop_jerk = (limits.stop_linear_jerk_m_s3, limits.stop_angular_jerk_rad_s3)
        if hard:
            inp.max_acceleration = list(stop_accel)
            inp.max_jerk = list(stop_jerk)
        else:
            accel = [limits.max_linear_accel_m_s2, limits.max_angular_accel_rad_s2]
            jerk = [limits.max_linear_jerk_m_s3, limits.max_angular_jerk_rad_s3]
            bounds = (
                (-limits.max_reverse_m_s, limits.max_forward_m_s),
                (-limits.max_yaw_rate_rad_s, limits.max_yaw_rate_rad_s),
            )
            current = (
                (state.v_m_s, state.accel_m_s2),
                (state.omega_rad_s, state.angular_accel_rad_s2),
            )
            for i, ((v, a), (low, high)) in enumerate(zip(current, bounds, strict=True)):
                # Leaving a hard ramp: if the normal limits cannot take the acceleration back to
                # zero without overshooting the speed limits, finish with the stop jerk (and
                # no more than the acceleration it already has).
                settle = v + a * abs(a) / (2.0 * jerk[i])
                if abs(a) > accel[i] or not low <= settle <= high:
                    accel[i] = min(max(accel[i], abs(a)), stop_accel[i])
                    jerk[i] = stop_jerk[i]
            inp.max_acceleration = accel
            inp.max_jerk = jerk
        result = self._otg.calculate(inp, self._trajectory)
        if result not in (Result.Working, Result.Finished):
            raise RuntimeError(f"ruckig returned {result}")
        duration = float(self._trajectory.duration)
        if dt_s >= duration:
            return VelocityState(target[0], target[1], 0.0, 0.0)
        _, velocity, acceleration = self._trajectory.at_time(dt_s)
        return VelocityState(
            float(velocity[0]), float(velocity[1]), float(acceleration[0]), float(acceleration[1])
        )

    def _emergency(self, dt_s: float) -> VelocityState:
        """Fallback without ruckig: decelerate linearly at the stop accelerations."""
        limits = self.limits
        state = self._state

        def toward_zero(value: float, rate: float) -> float:
            step = rate * dt_s
            return 0.0 if abs(value) <= step else value - math.copysign(step, value)

        return VelocityState(
            toward_zero(state.v_m_s, limits.stop_linear_accel_m_s2),
            toward_zero(state.omega_rad_s, limits.stop_angular_accel_rad_s2),
            0.0,
            0.0,
        )
