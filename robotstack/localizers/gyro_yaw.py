"""Gyro-aided wheel odometry: translation from the wheels, heading change from the gyroscope.

Each wheel interval (t0, t1] is integrated as an arc (as wheel odometry does) whose distance is
the wheels' and whose heading change is the integral of the gyro's z rate in base_link over the
same interval, minus the estimated bias. The gyro part:

- samples are turned into base_link by the mount (``imu_to_base``) and integrated into a
  cumulative angle; a sample's rate holds from its predecessor's stamp to its own (piecewise
  constant, so the integral over any interval is an interpolation of the cumulative angle);
- a gap longer than ``max_imu_gap_s`` between samples starts a new segment: intervals that
  begin before the segment are not covered;
- **bias at standstill**: when both wheels have moved less than ``still_tolerance_m`` over the
  last ``still_s`` (and no interval in that window was rejected), the chair stands still: the
  heading is held (no integration) and the gyro's mean rate over the interval updates the
  bias, a running mean over the first ``bias_time_constant_s`` of stillness and an exponential
  average with that time constant after it, so a slowly drifting bias is tracked;
- **fallback to wheel yaw**: a wheel interval waits for IMU samples that cover it; once the
  newest wheel sample is more than ``stale_s`` ahead of the newest IMU sample (IMU missing,
  stalled or unplugged) or the interval began before the current IMU segment, that interval
  takes the wheels' heading change ``(dr - dl) / track`` instead, counted in
  :attr:`GyroCounters.wheel_yaw_intervals`. The estimate stays OK: it is then plain wheel
  odometry, which is what the selector used before there was a gyro.
"""

from __future__ import annotations

import bisect
from collections import deque
from dataclasses import dataclass

import numpy as np

from robotstack.clock import NS_PER_S, seconds_to_ns
from robotstack.drivers.joyunit.feedback import WheelFeedback
from robotstack.drivers.joyunit.odometry import WheelOdometry, integrate_arc
from robotstack.errors import InputError
from robotstack.estimate import ODOM_FRAME, PoseEstimate, Status
from robotstack.geometry import Pose2D
from robotstack.imu import ImuSample


@dataclass
class GyroCounters:
    """Intervals integrated with the gyro's heading, with the wheels' (fallback), held still;
    IMU gaps that started a new segment; IMU samples out of order; bias updates."""

    gyro_intervals: int = 0
    wheel_yaw_intervals: int = 0
    still_intervals: int = 0
    imu_gaps: int = 0
    imu_out_of_order: int = 0
    bias_updates: int = 0


class GyroAngle:
    """The cumulative z angle (rad, base_link) of the gyro samples of the current segment."""

    def __init__(self, imu_to_base: np.ndarray, *, max_gap_s: float) -> None:
        rotation = np.asarray(imu_to_base, dtype=float)
        if rotation.shape != (3, 3) or not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-6):
            raise InputError("imu_to_base must be a 3x3 rotation matrix", field="imu_mount")
        self._z_row = rotation[2].tolist()
        self._max_gap_ns = seconds_to_ns(max_gap_s)
        self._stamps: list[int] = []
        self._angles: list[float] = []
        self.segment_start_ns: int | None = None

    @property
    def newest_ns(self) -> int | None:
        """Stamp of the newest sample, None before the first."""
        return self._stamps[-1] if self._stamps else None

    def add(self, sample: ImuSample, counters: GyroCounters) -> None:
        """Append one sample (out-of-order ones are counted and dropped)."""
        w = sample.angular_velocity_rad_s
        z = self._z_row
        rate = z[0] * w[0] + z[1] * w[1] + z[2] * w[2]
        stamp = sample.stamp_ns
        last = self.newest_ns
        if last is not None and stamp <= last:
            counters.imu_out_of_order += 1
            return
        if last is None or stamp - last > self._max_gap_ns:
            if last is not None:
                counters.imu_gaps += 1
            self._stamps, self._angles = [stamp], [0.0]
            self.segment_start_ns = stamp
            return
        self._stamps.append(stamp)
        self._angles.append(self._angles[-1] + rate * (stamp - last) / NS_PER_S)

    def covers(self, t0_ns: int, t1_ns: int) -> bool:
        """Whether the segment holds the whole of (t0, t1]."""
        start, newest = self.segment_start_ns, self.newest_ns
        return start is not None and newest is not None and start <= t0_ns and t1_ns <= newest

    def angle(self, t0_ns: int, t1_ns: int) -> float:
        """Raw (bias not removed) angle turned over (t0, t1]; the interval must be covered."""
        return self._at(t1_ns) - self._at(t0_ns)

    def _at(self, t_ns: int) -> float:
        i = bisect.bisect_left(self._stamps, t_ns)
        if self._stamps[i] == t_ns:
            return self._angles[i]
        t_a, t_b = self._stamps[i - 1], self._stamps[i]
        a, b = self._angles[i - 1], self._angles[i]
        return a + (b - a) * (t_ns - t_a) / (t_b - t_a)

    def discard_before(self, t_ns: int) -> None:
        """Drop samples no interval from ``t_ns`` on needs (one at or before it stays)."""
        i = bisect.bisect_right(self._stamps, t_ns) - 1
        if i > 0:
            del self._stamps[:i]
            del self._angles[:i]


@dataclass(frozen=True, slots=True)
class _Interval:
    t0_ns: int
    t1_ns: int
    step: tuple[float, float] | None  # (left, right) wheel distance (m); None: not integrated


class WheelGyroOdometry:
    """See the module docstring. ``wheel`` supplies the wheel distances (and its plausibility
    gates); ``initial_bias_rad_s`` is the z bias (base_link) assumed before any standstill."""

    def __init__(
        self,
        wheel: WheelOdometry,
        imu_to_base: np.ndarray,
        *,
        stale_s: float = 0.1,
        max_imu_gap_s: float = 0.05,
        still_s: float = 0.5,
        still_tolerance_m: float = 0.002,
        bias_time_constant_s: float = 10.0,
        initial_bias_rad_s: float = 0.0,
        source: str = "wheel-gyro-odometry",
    ) -> None:
        self.wheel = wheel
        self.source = source
        self.gyro = GyroAngle(imu_to_base, max_gap_s=max_imu_gap_s)
        self.counters = GyroCounters()
        self.bias_rad_s = initial_bias_rad_s
        self._stale_ns = seconds_to_ns(stale_s)
        self._still_ns = seconds_to_ns(still_s)
        self._still_tolerance_m = still_tolerance_m
        self._bias_tau_s = bias_time_constant_s
        self._still_time_s = 0.0
        self._pose = Pose2D.identity()
        self._pending: deque[_Interval] = deque()
        self._window: deque[_Interval] = deque()
        #: Heading change (rad) applied for each interval of the window.
        self._turned: deque[float] = deque()
        self._is_still = False
        self._last_wheel_ns: int | None = None
        self._estimate: PoseEstimate | None = None

    @property
    def estimate(self) -> PoseEstimate | None:
        """The estimate at the newest integrated wheel interval, None before the first sample."""
        return self._estimate

    def reset(self, initial_pose: Pose2D | None = None) -> None:
        """Start over from ``initial_pose``; the bias estimate is kept (it belongs to the IMU)."""
        self.wheel.reset(initial_pose)
        self._pose = initial_pose or Pose2D.identity()
        self._pending.clear()
        self._window.clear()
        self._turned.clear()
        self._is_still = False
        self._last_wheel_ns = None
        self._estimate = None

    def update(self, wheel: list[WheelFeedback], imu: list[ImuSample]) -> PoseEstimate | None:
        """Take new samples (each list oldest first) and integrate every interval that can be."""
        for sample in imu:
            self.gyro.add(sample, self.counters)
        for feedback in wheel:
            self._add_wheel(feedback)
        self._integrate()
        if self._pending:
            self.gyro.discard_before(self._pending[0].t0_ns)
        elif self._last_wheel_ns is not None:
            self.gyro.discard_before(self._last_wheel_ns)
        return self._estimate

    def _add_wheel(self, feedback: WheelFeedback) -> None:
        last = self._last_wheel_ns
        if last is not None and feedback.stamp_ns <= last:
            self.wheel.update(feedback)  # counted there as out of order
            return
        self.wheel.update(feedback)
        self._last_wheel_ns = feedback.stamp_ns
        if last is None:
            self._estimate = PoseEstimate(
                feedback.stamp_ns, self.source, ODOM_FRAME, Status.INITIALIZING, pose=self._pose
            )
            return
        self._pending.append(_Interval(last, feedback.stamp_ns, self.wheel.last_step))

    def _integrate(self) -> None:
        newest_imu = self.gyro.newest_ns
        while self._pending:
            interval = self._pending[0]
            covered = self.gyro.covers(interval.t0_ns, interval.t1_ns)
            lost = (
                newest_imu is None
                or self._last_wheel_ns - newest_imu > self._stale_ns  # type: ignore[operator]
                or (self.gyro.segment_start_ns or 0) > interval.t0_ns
            )
            if not covered and not lost:
                return  # wait for the IMU samples of this interval
            self._pending.popleft()
            self._apply(interval, covered)

    def _apply(self, interval: _Interval, covered: bool) -> None:
        dt_s = (interval.t1_ns - interval.t0_ns) / NS_PER_S
        was_still = self._is_still
        self._is_still = self._still(interval)
        pose = self._pose
        if self._is_still and not was_still:
            # A standstill began a window ago: take back the heading integrated meanwhile.
            taken = sum(self._turned) - self._turned[-1]
            pose = Pose2D(pose.x, pose.y, pose.yaw - taken)
        if self._is_still:
            self.counters.still_intervals += 1
            if covered:
                self._update_bias(self.gyro.angle(interval.t0_ns, interval.t1_ns) / dt_s, dt_s)
            dtheta = 0.0
        elif covered:
            self.counters.gyro_intervals += 1
            dtheta = self.gyro.angle(interval.t0_ns, interval.t1_ns) - self.bias_rad_s * dt_s
        elif interval.step is not None:
            self.counters.wheel_yaw_intervals += 1
            dl, dr = interval.step
            dtheta = (dr - dl) / self.wheel.geometry.track_m
        else:
            dtheta = 0.0
        ds = 0.0 if interval.step is None else 0.5 * (interval.step[0] + interval.step[1])
        self._turned[-1] = dtheta
        self._pose = integrate_arc(pose, ds, dtheta)
        self._estimate = PoseEstimate(
            interval.t1_ns, self.source, ODOM_FRAME, Status.OK, pose=self._pose
        )

    def _still(self, interval: _Interval) -> bool:
        window = self._window
        window.append(interval)
        self._turned.append(0.0)
        while window and window[0].t0_ns < interval.t1_ns - self._still_ns:
            window.popleft()
            self._turned.popleft()
        if not window or interval.t1_ns - window[0].t0_ns < 0.9 * self._still_ns:
            return False
        if any(i.step is None for i in window):
            return False
        left = sum(i.step[0] for i in window if i.step is not None)
        right = sum(i.step[1] for i in window if i.step is not None)
        tolerance = self._still_tolerance_m
        return abs(left) < tolerance and abs(right) < tolerance and self._quiet(window)

    def _quiet(self, window: deque[_Interval]) -> bool:
        """No single interval moved a wheel by more than the tolerance (a push and back)."""
        tolerance = self._still_tolerance_m
        return all(
            abs(i.step[0]) < tolerance and abs(i.step[1]) < tolerance
            for i in window
            if i.step is not None
        )

    def _update_bias(self, rate_rad_s: float, dt_s: float) -> None:
        self._still_time_s += dt_s
        weight = min(1.0, dt_s / min(self._still_time_s, self._bias_tau_s))
        self.bias_rad_s += weight * (rate_rad_s - self.bias_rad_s)
        self.counters.bias_updates += 1
