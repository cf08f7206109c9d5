"""Wheel odometry: integrates :class:`WheelFeedback` into the odom→base_link pose.

Encoder profiles difference cumulative counters (unwrapping modulo the counter width); speed
profiles integrate the trapezoid of consecutive speed samples over the frames' own stamps. Each
interval is integrated as an exact circular arc, with a straight-line (midpoint) form when the
heading change is tiny. A wheel motion larger than the wheels can turn in the interval (with a
margin) is rejected and counted; so is an interval too long to integrate safely.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from robotstack.clock import NS_PER_S
from robotstack.drivers.joyunit.feedback import WheelFeedback
from robotstack.drivers.joyunit.profile import Geometry, Profile
from robotstack.estimate import ODOM_FRAME, PoseEstimate, Status
from robotstack.geometry import Pose2D

#: Below this heading change (rad) an interval is integrated along its mid-heading chord.
SMALL_DTHETA_RAD = 1e-6
#: Rejections in a row after which a counter is taken as the new baseline (a unit restart).
REBASELINE_AFTER = 3


def integrate_arc(pose: Pose2D, ds_m: float, dtheta_rad: float) -> Pose2D:
    """``pose`` advanced by a distance ``ds_m`` along an arc turning by ``dtheta_rad``."""
    if abs(dtheta_rad) < SMALL_DTHETA_RAD:
        mid = pose.yaw + 0.5 * dtheta_rad
        return Pose2D(
            pose.x + ds_m * math.cos(mid), pose.y + ds_m * math.sin(mid), pose.yaw + dtheta_rad
        )
    radius = ds_m / dtheta_rad
    yaw1 = pose.yaw + dtheta_rad
    return Pose2D(
        pose.x + radius * (math.sin(yaw1) - math.sin(pose.yaw)),
        pose.y - radius * (math.cos(yaw1) - math.cos(pose.yaw)),
        yaw1,
    )


def unwrap_delta(current: int, previous: int, modulus: int) -> int:
    """Signed counter difference in (-modulus/2, modulus/2]."""
    half = modulus // 2
    delta = (current - previous) % modulus
    return delta - modulus if delta > half else delta


@dataclass
class OdometryCounters:
    """What the integrator has seen: accepted samples, rejected jumps and gaps."""

    accepted: int = 0
    rejected_jumps: int = 0
    rejected_gaps: int = 0
    out_of_order: int = 0


class WheelOdometry:
    """Integrates wheel feedback into poses in frame ``odom``.

    ``max_wheel_speed_m_s`` bounds plausible wheel surface speed (a profile's
    ``feedback.max_plausible_speed_m_s``, see :meth:`from_profile`); a sample implying more than
    ``jump_margin`` times it (plus two counts of slack) is rejected. Intervals longer than
    ``max_gap_s`` are not integrated (speed profiles) or not unwrapped when ambiguous (counters);
    the pose holds and the sample becomes the new baseline. ``last_step`` is the (left, right)
    wheel distance (m) of the last interval, None before the first interval and when the last
    interval was not integrated.
    """

    def __init__(
        self,
        geometry: Geometry,
        *,
        max_wheel_speed_m_s: float,
        jump_margin: float = 1.5,
        max_gap_s: float = 0.5,
        source: str = "wheel-odometry",
    ) -> None:
        self.geometry = geometry
        self.source = source
        self._max_wheel_speed = max_wheel_speed_m_s
        self._margin = jump_margin
        self._max_gap_ns = round(max_gap_s * NS_PER_S)
        self.counters = OdometryCounters()
        self._pose = Pose2D.identity()
        self._last: WheelFeedback | None = None
        self._rejected_in_row = 0
        self._distance_m = 0.0
        self._estimate: PoseEstimate | None = None
        self.last_step: tuple[float, float] | None = None

    @classmethod
    def from_profile(cls, profile: Profile, *, source: str = "wheel-odometry") -> WheelOdometry:
        """Odometry with the profile's geometry and its feedback's plausibility gate."""
        return cls(
            profile.geometry,
            max_wheel_speed_m_s=profile.feedback.max_plausible_speed_m_s,
            source=source,
        )

    @property
    def pose(self) -> Pose2D:
        """Current odom→base_link pose."""
        return self._pose

    @property
    def distance_m(self) -> float:
        """Path length travelled by the base (m), sum of |ds|."""
        return self._distance_m

    @property
    def estimate(self) -> PoseEstimate | None:
        """The latest estimate, None before the first sample."""
        return self._estimate

    def reset(self, initial_pose: Pose2D | None = None) -> None:
        """Forget the baseline and start from ``initial_pose`` (identity by default)."""
        self._pose = initial_pose or Pose2D.identity()
        self._last = None
        self._rejected_in_row = 0
        self._distance_m = 0.0
        self._estimate = None
        self.last_step = None

    def update(self, sample: WheelFeedback) -> PoseEstimate:
        """Integrate one sample; returns the estimate at the sample's stamp (INITIALIZING for the
        first sample, which only sets the baseline)."""
        last = self._last
        if last is not None and sample.stamp_ns < last.stamp_ns:
            self.counters.out_of_order += 1
            assert self._estimate is not None
            return self._estimate
        if last is None:
            self._last = sample
            self._estimate = PoseEstimate(
                sample.stamp_ns, self.source, ODOM_FRAME, Status.INITIALIZING, pose=self._pose
            )
            return self._estimate
        dt_ns = sample.stamp_ns - last.stamp_ns
        step = self._wheel_distances(last, sample, dt_ns)
        self.last_step = step
        if step is not None:
            dl, dr = step
            ds = 0.5 * (dl + dr)
            dtheta = (dr - dl) / self.geometry.track_m
            self._pose = integrate_arc(self._pose, ds, dtheta)
            self._distance_m += abs(ds)
            self.counters.accepted += 1
        self._estimate = PoseEstimate(
            sample.stamp_ns, self.source, ODOM_FRAME, Status.OK, pose=self._pose
        )
        return self._estimate

    def _accept_baseline(self, sample: WheelFeedback) -> None:
        self._last = sample
        self._rejected_in_row = 0

    def _reject(self, sample: WheelFeedback) -> None:
        self.counters.rejected_jumps += 1
        self._rejected_in_row += 1
        if self._rejected_in_row >= REBASELINE_AFTER:
            self._accept_baseline(sample)

    def _wheel_distances(
        self, last: WheelFeedback, sample: WheelFeedback, dt_ns: int
    ) -> tuple[float, float] | None:
        geometry = self.geometry
        dt_s = dt_ns / NS_PER_S
        if sample.counts is not None and last.counts is not None:
            modulus = sample.count_modulus
            per_rev = geometry.counts_per_wheel_rev
            assert modulus is not None and per_rev is not None
            if modulus != last.count_modulus:
                self._accept_baseline(sample)
                self.counters.rejected_gaps += 1
                return None
            max_rad = self._margin * self._max_wheel_speed * dt_s / geometry.wheel_radius_m
            max_counts = max_rad / math.tau * per_rev + 2.0
            if max_counts >= modulus / 2:
                # Too long since the last frame to tell how often the counter wrapped.
                self._accept_baseline(sample)
                self.counters.rejected_gaps += 1
                return None
            deltas = [
                unwrap_delta(c, p, modulus) for c, p in zip(sample.counts, last.counts, strict=True)
            ]
            if any(abs(d) > max_counts for d in deltas):
                self._reject(sample)
                return None
            self._accept_baseline(sample)
            to_rad = math.tau / per_rev
            return (
                deltas[0] * to_rad * geometry.left_radius_m,
                deltas[1] * to_rad * geometry.right_radius_m,
            )
        if sample.speeds_rad_s is not None and last.speeds_rad_s is not None:
            limit = self._margin * self._max_wheel_speed / geometry.wheel_radius_m
            if any(abs(s) > limit for s in sample.speeds_rad_s):
                self.counters.rejected_jumps += 1
                return None
            if dt_ns > self._max_gap_ns:
                self._accept_baseline(sample)
                self.counters.rejected_gaps += 1
                return None
            self._accept_baseline(sample)
            mean_l = 0.5 * (sample.speeds_rad_s[0] + last.speeds_rad_s[0])
            mean_r = 0.5 * (sample.speeds_rad_s[1] + last.speeds_rad_s[1])
            return (mean_l * dt_s * geometry.left_radius_m, mean_r * dt_s * geometry.right_radius_m)
        # The feedback kind changed (a different profile): start over from here.
        self._accept_baseline(sample)
        self.counters.rejected_gaps += 1
        return None
