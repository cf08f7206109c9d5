"""The navigation core: localization steps, map→odom correction, and the control decision.

Pure and single-threaded: the caller passes every stamp (stack clock, ns), so the same code runs
on the chair (driven by the runtime's threads) and in the simulator (driven by a manual clock).

- :meth:`Navigator.on_wheel_feedback` feeds the interoceptive localizer (wheel odometry) at the
  drive's feedback rate and keeps its odom→base_link estimates; :meth:`Navigator.on_imu` feeds
  IMU samples to it when it is the gyro-aided ``wheel-gyro-odometry``.
- :meth:`Navigator.on_frame` runs one localization step at a camera frame, in three parts a
  runtime may run in different threads: :meth:`~Navigator.localize` (every localizer, the front
  end once), :meth:`~Navigator.select` (the odometry pose interpolated at the frame's stamp from
  the published :attr:`~Navigator.odometry_history`, one selector step) and
  :meth:`~Navigator.apply` (a selected pose updates the REP-105 correction
  ``T_map_odom = T_map_base(t) · T_odom_base(t)⁻¹``).
- :meth:`Navigator.command` runs at the control rate (50 Hz) independently of the camera: the
  pose is the newest odometry moved by the last correction, and the follower's command is used
  only while localization is valid. No valid map, a correction older than ``max_pose_age_s``, or
  stale odometry → zero, with the reason in :attr:`NavCommand.state`.
"""

from __future__ import annotations

import collections
import enum
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from robotstack.clock import seconds_to_ns
from robotstack.control.follower import FollowerCommand, FollowerState, WaypointFollower
from robotstack.estimate import PoseEstimate
from robotstack.geometry import Pose2D
from robotstack.localizer_contract import IMU, STEREO_FRAME, WHEEL_ODOMETRY, LocalizerKind
from robotstack.runtime.pipeline import LocalizationPipeline
from robotstack.selection.selector import MapSelector, SelectionResult
from robotstack.selection.steps import EstimateBuffer, StepPolicy


class NavState(enum.StrEnum):
    """Why the command is what it is."""

    FOLLOWING = "following"
    GOAL_REACHED = "goal_reached"
    NOT_LOCALIZED = "not_localized"  # no selection yet, or the last step selected no map
    POSE_STALE = "pose_stale"  # the last valid selection is older than max_pose_age_s
    ODOMETRY_STALE = "odometry_stale"
    FOLLOWER_STOP = "follower_stop"  # the follower itself stopped (off route, ...)


@dataclass(frozen=True)
class NavCommand:
    """One control decision: ``v_m_s``/``omega_rad_s`` (base_link), the state, the pose used
    (map frame), and the follower's output when it ran."""

    stamp_ns: int
    v_m_s: float
    omega_rad_s: float
    state: NavState
    reason: str
    pose: Pose2D | None = None
    follower: FollowerCommand | None = None


@dataclass
class LocalizationStep:
    """What one frame produced: every localizer's estimate and the selector's result."""

    stamp_ns: int
    estimates: Mapping[str, PoseEstimate]
    odometry: PoseEstimate | None
    selection: SelectionResult


@dataclass
class NavigatorStats:
    """Counters for the status line and the report."""

    frames: int = 0
    selections: int = 0
    zero_commands: int = 0
    last_reason: str = ""
    states: dict[str, int] = field(default_factory=dict)


class Navigator:
    """Localization + selection + following; see the module docstring.

    ``max_pose_age_s``: how old (s) the last valid selection may be before the robot stops;
    ``max_odom_age_s``: how old the newest odometry may be; ``map_names``: the map localizers
    when they run outside ``pipeline`` (in a worker process that passes their estimates to
    :meth:`on_estimates`), ``None`` when they are the pipeline's own.
    """

    def __init__(
        self,
        *,
        pipeline: LocalizationPipeline,
        selector: MapSelector,
        follower: WaypointFollower,
        max_pose_age_s: float = 0.3,
        max_odom_age_s: float = 0.2,
        odometry_history_s: float = 2.0,
        map_names: Sequence[str] | None = None,
    ) -> None:
        odometers = pipeline.names(LocalizerKind.INTEROCEPTIVE)
        if len(odometers) != 1:
            raise ValueError(f"need exactly one interoceptive localizer, got {odometers}")
        self.pipeline = pipeline
        self.selector = selector
        self.follower = follower
        self.odom_name = odometers[0]
        own_maps = pipeline.names(LocalizerKind.MAP)
        if map_names is not None and own_maps:
            raise ValueError(f"map_names given, but the pipeline has map localizers {own_maps}")
        self.map_names = list(map_names) if map_names is not None else own_maps
        self._odom: collections.deque[PoseEstimate] = collections.deque()
        #: The wheel odometry's OK estimates of the last ``odometry_history_s`` (and the newest
        #: one before), oldest first; replaced whole at every new one, so another thread may
        #: read it (:meth:`select`).
        self.odometry_history: tuple[PoseEstimate, ...] = ()
        self._max_pose_age_ns = seconds_to_ns(max_pose_age_s)
        self._max_odom_age_ns = seconds_to_ns(max_odom_age_s)
        self._history_ns = seconds_to_ns(odometry_history_s)
        self.map_to_odom: Pose2D | None = None
        #: The stamp of the selector step that set :attr:`map_to_odom` (kept when a later step
        #: selects nothing, as the correction is).
        self.map_to_odom_stamp_ns: int | None = None
        self.map_frame: str | None = None
        self._fix_ns: int | None = None
        self.last_step: LocalizationStep | None = None
        self.last_odometry: PoseEstimate | None = None
        self.stats = NavigatorStats()

    def on_wheel_feedback(self, stamp_ns: int, feedback: object) -> PoseEstimate | None:
        """Feed one wheel feedback sample; returns the odometry estimate (or ``None``)."""
        return self._odometry(stamp_ns, {WHEEL_ODOMETRY: feedback})

    def on_imu(self, stamp_ns: int, samples: object) -> PoseEstimate | None:
        """Feed IMU samples (a sequence of ``ImuSample``, oldest first) to the localizers that
        take them (``wheel-gyro-odometry``); returns the odometry estimate (or ``None``)."""
        return self._odometry(stamp_ns, {IMU: samples})

    def _odometry(self, stamp_ns: int, inputs: Mapping[str, object]) -> PoseEstimate | None:
        estimate = self.pipeline.process(stamp_ns, inputs).get(self.odom_name)
        if estimate is not None and estimate.ok:
            last = self.last_odometry
            if last is None or estimate.stamp_ns > last.stamp_ns:
                history = self._odom
                history.append(estimate)
                oldest_ns = estimate.stamp_ns - self._history_ns  # keep the newest one before
                while len(history) > 1 and history[1].stamp_ns <= oldest_ns:
                    history.popleft()
                self.odometry_history = tuple(history)
                self.last_odometry = estimate
        return estimate

    def on_frame(self, stamp_ns: int, frame: object) -> LocalizationStep:
        """One localization step at a camera frame stamped ``stamp_ns``:
        :meth:`localize` then :meth:`on_estimates`."""
        return self.on_estimates(stamp_ns, self.localize(stamp_ns, frame))

    def localize(self, stamp_ns: int, frame: object) -> dict[str, PoseEstimate]:
        """The slow part of a step: the front end and every map localizer on one frame. It
        touches neither the odometry nor the correction, so a runtime may run it in another
        thread than :meth:`command` (or in another process, passing the estimates on)."""
        return self.pipeline.process(stamp_ns, {STEREO_FRAME: frame})

    def on_estimates(
        self, stamp_ns: int, estimates: Mapping[str, PoseEstimate]
    ) -> LocalizationStep:
        """:meth:`select` then :meth:`apply` (one thread)."""
        return self.apply(self.select(stamp_ns, estimates))

    def select(self, stamp_ns: int, estimates: Mapping[str, PoseEstimate]) -> LocalizationStep:
        """One selector step over the maps' ``estimates`` (by localizer name) at ``stamp_ns``,
        with the odometry interpolated at that stamp from :attr:`odometry_history`. It touches
        only the selector, so a runtime may run it where the estimates arrive (one thread at a
        time); :meth:`apply` then takes the result in the thread of :meth:`command`."""
        maps = {name: estimates[name] for name in self.map_names if name in estimates}
        history = EstimateBuffer(self.odom_name, self.odometry_history)
        odometry = history.sample(stamp_ns, StepPolicy.INTERPOLATE, self._max_odom_age_ns)
        result = self.selector.step(stamp_ns, maps, odometry)
        return LocalizationStep(stamp_ns, dict(estimates), odometry, result)

    def apply(self, step: LocalizationStep) -> LocalizationStep:
        """Take a :meth:`select` result: a selected pose updates the map→odom correction (and
        its stamp, from which :meth:`command` ages it); no selection clears it."""
        self.stats.frames += 1
        result, odometry = step.selection, step.odometry
        if result.ok and result.estimate is not None and odometry is not None:
            assert result.pose is not None and odometry.pose is not None
            self.map_to_odom = result.pose @ odometry.pose.inverse()
            self.map_to_odom_stamp_ns = step.stamp_ns
            self.map_frame = result.estimate.frame
            self._fix_ns = step.stamp_ns
            self.stats.selections += 1
        else:
            self._fix_ns = None
        self.last_step = step
        return step

    def pose(self, now_ns: int) -> tuple[Pose2D | None, NavState, str]:
        """The current map→base_link pose, or ``None`` with the reason it is not valid."""
        if self._fix_ns is None or self.map_to_odom is None:
            status = self.last_step.selection.status.value if self.last_step else "no frame yet"
            return None, NavState.NOT_LOCALIZED, f"no valid map selection ({status})"
        if now_ns - self._fix_ns > self._max_pose_age_ns:
            age = (now_ns - self._fix_ns) / 1e9
            return None, NavState.POSE_STALE, f"last valid selection {age:.2f} s old"
        odometry = self.last_odometry
        if (
            odometry is None
            or odometry.pose is None
            or (now_ns - odometry.stamp_ns > self._max_odom_age_ns)
        ):
            return None, NavState.ODOMETRY_STALE, "wheel odometry stale"
        return self.map_to_odom @ odometry.pose, NavState.FOLLOWING, "localized"

    def command(self, now_ns: int) -> NavCommand:
        """The velocity command for this control cycle (zero unless localization is valid)."""
        pose, state, reason = self.pose(now_ns)
        if pose is None:
            return self._count(NavCommand(now_ns, 0.0, 0.0, state, reason))
        follow = self.follower.command(pose)
        if follow.state is FollowerState.FOLLOWING:
            return self._count(
                NavCommand(
                    now_ns,
                    follow.v_m_s,
                    follow.omega_rad_s,
                    NavState.FOLLOWING,
                    "following",
                    pose,
                    follow,
                )
            )
        nav_state = (
            NavState.GOAL_REACHED
            if follow.state is FollowerState.GOAL_REACHED
            else NavState.FOLLOWER_STOP
        )
        return self._count(
            NavCommand(now_ns, 0.0, 0.0, nav_state, follow.state.value, pose, follow)
        )

    def _count(self, command: NavCommand) -> NavCommand:
        if command.v_m_s == 0.0 and command.omega_rad_s == 0.0:
            self.stats.zero_commands += 1
        self.stats.last_reason = command.reason
        self.stats.states[command.state.value] = self.stats.states.get(command.state.value, 0) + 1
        return command
