"""Waypoint follower on a keyframe reference line (paper 001, Section IV, equations 2–5).

Each call of :meth:`WaypointFollower.command` takes the robot pose x_R (map frame, base_link) and:

1. projects x_R on the line, searching only forward from the current progress (so progress never
   moves back, and a loop route passing near its start cannot snap to the start); the nearest
   keyframe to that point is x_N (``progress_index``);
2. picks the target x_T, the first keyframe at least ``lookahead_m`` ahead of the progress point
   along the line (or, with ``interpolate_target``, the point exactly that far ahead);
3. computes t_D = ||t_T − t_R|| (eq. 2) and the **signed** heading error
   θ_D = wrap(θ_T − θ_R) (eq. 3 writes |θ_T − θ_R|, which loses the direction to turn);
4. commands V_T = V_m if |θ_D| <= θ_h, else V_m / 2 (eq. 4), and V_θ = θ_D / α (eq. 5), clamped
   to ``max_yaw_rate_rad_s``; V_T optionally scales down over the last ``slowdown_distance_m``.

Target orientation θ_T (``target_heading``):

- ``"bearing"`` (default): the direction from x_R to x_T, atan2(y_T − y_R, x_T − x_R). This steers
  the robot back onto the line when it is off to one side.
- ``"keyframe"``: the yaw of the target keyframe, the literal reading of the paper. It aligns the
  heading with the line but does not by itself remove a lateral offset.

The follower is pure: no clock, no I/O; state is the progress along the line and whether the goal
was reached. It fails to a stop: no pose → zero with state ``no_localization``; farther than
``max_cross_track_m`` from the line (searched forward from the progress, which then stays
where it is) → zero with ``off_route``; within ``goal_tolerance_m`` of the
last keyframe (or past it) once progress reached the final stretch → zero with ``goal_reached``,
latched until :meth:`WaypointFollower.reset`.

Switching the selected map does not disturb it: aligned maps share one frame, the runtime keeps
one line and one follower, and a small jump of the pose moves the projection a little, never
back along the line.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from robotstack.control.reference_line import ReferenceLine
from robotstack.errors import ConfigError
from robotstack.geometry import Pose2D, wrap_angle
from robotstack.ranges import NON_NEGATIVE, POSITIVE, Range, check_fields


class TargetHeading(enum.StrEnum):
    """Which orientation θ_T the heading error is taken against (see the module docstring)."""

    BEARING = "bearing"
    KEYFRAME = "keyframe"


class FollowerState(enum.StrEnum):
    """What the follower is doing; every state but ``FOLLOWING`` commands zero."""

    FOLLOWING = "following"
    GOAL_REACHED = "goal_reached"
    NO_LOCALIZATION = "no_localization"
    OFF_ROUTE = "off_route"


#: The range of each numeric parameter.
_RANGES = {
    "max_speed_m_s": POSITIVE,
    "heading_threshold_rad": Range(0.0, math.pi, low_open=True),
    "alpha_s": POSITIVE,
    "lookahead_m": POSITIVE,
    "max_yaw_rate_rad_s": POSITIVE,
    "goal_tolerance_m": POSITIVE,
    "search_window_m": POSITIVE,
    "max_cross_track_m": POSITIVE,
    "slowdown_distance_m": NON_NEGATIVE,
    "min_speed_m_s": NON_NEGATIVE,
}


@dataclass(frozen=True, kw_only=True)
class FollowerParams:
    """Follower parameters (SI units).

    - ``max_speed_m_s``: V_m, the translational speed on the line (m/s, > 0).
    - ``heading_threshold_rad``: θ_h; above it V_T is halved (rad, in (0, pi]).
    - ``alpha_s``: α of eq. 5, V_θ = θ_D / α (s, > 0).
    - ``lookahead_m``: distance from x_N to the target x_T along the line (m, > 0).
    - ``max_yaw_rate_rad_s``: clamp of |V_θ| (rad/s, > 0).
    - ``goal_tolerance_m``: goal reached within this distance of the last keyframe (m, > 0).
    - ``search_window_m``: how far ahead of the progress the nearest point is searched (m, > 0);
      keep it below the distance at which the route comes back near itself.
    - ``max_cross_track_m``: farther than this from the line → stop, ``off_route`` (m, > 0).
    - ``target_heading``: ``bearing`` (default) or ``keyframe``.
    - ``interpolate_target``: target the point exactly ``lookahead_m`` ahead instead of the next
      keyframe at or beyond it (smoother with sparse keyframes).
    - ``slowdown_distance_m``: over this remaining arc length V_T falls linearly towards
      ``min_speed_m_s`` (m, >= 0; 0 disables).
    - ``min_speed_m_s``: floor of the slow-down (m/s, >= 0, <= ``max_speed_m_s``).
    """

    max_speed_m_s: float = 0.5
    heading_threshold_rad: float = 0.35
    alpha_s: float = 1.0
    lookahead_m: float = 1.0
    max_yaw_rate_rad_s: float = 0.8
    goal_tolerance_m: float = 0.2
    search_window_m: float = 2.0
    max_cross_track_m: float = 1.0
    target_heading: TargetHeading = TargetHeading.BEARING
    interpolate_target: bool = False
    slowdown_distance_m: float = 1.0
    min_speed_m_s: float = 0.1

    def __post_init__(self) -> None:
        check_fields(self, _RANGES)
        if self.min_speed_m_s > self.max_speed_m_s:
            raise ConfigError(
                f"must not exceed max_speed_m_s ({self.max_speed_m_s}), got {self.min_speed_m_s}",
                field="min_speed_m_s",
            )
        try:
            heading = TargetHeading(self.target_heading)
        except ValueError:
            known = ", ".join(h.value for h in TargetHeading)
            raise ConfigError(
                f"must be one of {known}, got {self.target_heading!r}", field="target_heading"
            ) from None
        object.__setattr__(self, "target_heading", heading)


@dataclass(frozen=True)
class FollowerCommand:
    """One follower output.

    - ``v_m_s``: forward speed V_T (m/s, base_link x); ``omega_rad_s``: yaw rate V_θ (rad/s,
      counter-clockwise positive). Both are 0 unless ``state`` is ``FOLLOWING``.
    - ``progress_index``: x_N, the keyframe nearest the progress point; ``target_index``: the
      keyframe x_T (with ``interpolate_target``, the first keyframe at or after the target point).
    - ``progress_m``: arc length of the progress point (m); ``remaining_m``: arc length left (m).
    - ``cross_track_error_m``: signed distance to the nearest point of the line at or ahead of
      the progress, positive left of it (m); ``None`` without a pose. Behind the progress point
      it includes the along-track gap; measure path error against the whole line instead.
    - ``heading_error_rad``: θ_D, signed and wrapped; ``distance_to_target_m``: t_D (m); both
      ``None`` when no target was computed.
    """

    v_m_s: float
    omega_rad_s: float
    state: FollowerState
    progress_index: int
    target_index: int
    cross_track_error_m: float | None
    progress_m: float
    remaining_m: float
    heading_error_rad: float | None = None
    distance_to_target_m: float | None = None


class WaypointFollower:
    """Follows a :class:`ReferenceLine` with the paper's rule (see the module docstring)."""

    def __init__(self, line: ReferenceLine, params: FollowerParams | None = None) -> None:
        """``line`` in the map frame shared by every aligned map; ``params`` defaults if None."""
        self._line = line
        self._params = params if params is not None else FollowerParams()
        self._progress_m = 0.0
        self._goal_reached = False

    @property
    def line(self) -> ReferenceLine:
        """The reference line being followed."""
        return self._line

    @property
    def params(self) -> FollowerParams:
        """The parameters in use."""
        return self._params

    @property
    def progress_m(self) -> float:
        """Arc length (m) reached so far; it only grows until :meth:`reset`."""
        return self._progress_m

    @property
    def goal_reached(self) -> bool:
        """True once the goal was reached (latched until :meth:`reset`)."""
        return self._goal_reached

    def reset(self, start_index: int = 0) -> None:
        """Start over from keyframe ``start_index`` (0: the start of the line)."""
        if not 0 <= start_index < len(self._line):
            raise ConfigError(
                f"start index {start_index} is outside the line's 0..{len(self._line) - 1}",
                field="start_index",
            )
        self._progress_m = float(self._line.arc_m[start_index])
        self._goal_reached = False

    def _stopped(self, state: FollowerState, cross_track_m: float | None) -> FollowerCommand:
        line = self._line
        return FollowerCommand(
            v_m_s=0.0,
            omega_rad_s=0.0,
            state=state,
            progress_index=line.nearest_vertex_at(self._progress_m),
            target_index=self._target_index(),
            cross_track_error_m=cross_track_m,
            progress_m=self._progress_m,
            remaining_m=line.length_m - self._progress_m,
        )

    def _target_index(self) -> int:
        return self._line.vertex_at_or_after(self._progress_m + self._params.lookahead_m)

    def command(self, pose: Pose2D | None) -> FollowerCommand:
        """The velocity command for the robot at ``pose`` (map frame; ``None``: not localized)."""
        if pose is None:
            return self._stopped(FollowerState.NO_LOCALIZATION, None)
        p = self._params
        line = self._line
        proj = line.project(pose.x, pose.y, from_s_m=self._progress_m, window_m=p.search_window_m)
        if self._goal_reached:
            return self._stopped(FollowerState.GOAL_REACHED, proj.cross_track_m)
        if proj.distance_m > p.max_cross_track_m:
            # Progress stays: off the line, the nearest point says nothing about where we are.
            return self._stopped(FollowerState.OFF_ROUTE, proj.cross_track_m)
        self._progress_m = max(self._progress_m, proj.s_m)
        remaining_m = line.length_m - self._progress_m
        last = line.points_m[-1]
        to_goal_m = math.hypot(float(last[0]) - pose.x, float(last[1]) - pose.y)
        final_stretch = remaining_m <= max(p.lookahead_m, p.goal_tolerance_m)
        if final_stretch and (to_goal_m <= p.goal_tolerance_m or proj.beyond_end_m > 0.0):
            self._goal_reached = True
            return self._stopped(FollowerState.GOAL_REACHED, proj.cross_track_m)

        target_index = self._target_index()
        if p.interpolate_target:
            tx, ty = line.point_at(self._progress_m + p.lookahead_m)
        else:
            tx, ty = (float(v) for v in line.points_m[target_index])
        t_d = math.hypot(tx - pose.x, ty - pose.y)
        if p.target_heading is TargetHeading.KEYFRAME or t_d <= 1e-9:
            theta_t = float(line.yaws_rad[target_index])
        else:
            theta_t = math.atan2(ty - pose.y, tx - pose.x)
        theta_d = wrap_angle(theta_t - pose.yaw)

        v = p.max_speed_m_s if abs(theta_d) <= p.heading_threshold_rad else 0.5 * p.max_speed_m_s
        if p.slowdown_distance_m > 0.0 and remaining_m < p.slowdown_distance_m:
            v = min(v, max(p.min_speed_m_s, v * remaining_m / p.slowdown_distance_m))
        omega = min(max(theta_d / p.alpha_s, -p.max_yaw_rate_rad_s), p.max_yaw_rate_rad_s)
        return FollowerCommand(
            v_m_s=v,
            omega_rad_s=omega,
            state=FollowerState.FOLLOWING,
            progress_index=line.nearest_vertex_at(self._progress_m),
            target_index=target_index,
            cross_track_error_m=proj.cross_track_m,
            progress_m=self._progress_m,
            remaining_m=remaining_m,
            heading_error_rad=theta_d,
            distance_to_target_m=t_d,
        )
