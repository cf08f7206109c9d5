"""One closed-loop drive of the demo: the route under one condition, all maps, the selector.

The drive runs the navigation runtime that drives the chair
(:func:`robotstack.runtime.assembly.build_runtime` from the :class:`RobotConfig` of
:func:`demo_config`: the Joy Unit simulator peer on a python-can virtual bus, with drive noise,
and a :class:`~robotstack.runtime.chair_camera.ChairCamera` rendering where the simulated chair
is), in one of two ways:

- **stepped** (default): deterministic and faster than real time, on a :class:`ManualClock`.
  Each control cycle (``1 / control_hz``) the demo calls the runtime's own loop objects:
  ``ControlLoop.sense(now)`` (the simulator's true kinematics up to now — motor lag,
  acceleration limits, seeded wheel-radius error, slip and encoder noise — then the feedback
  into wheel odometry); every ``frame_every`` cycles ``LocalizationLoop.step()`` (a stereo pair
  rendered at the simulator's TRUE pose under the running condition, the front end once, every
  map, the selector step); then ``ControlLoop.act(now)`` (the frame's map→odom correction, the
  command through the velocity smoother and the safety supervisor onto the bus). Localization
  is instantaneous in simulated time (latency 0, no frame dropped).
- **realtime** (``realtime=True``): the same drive through the runtime's threads on the
  monotonic clock (control loop, camera thread at the camera rate, recording thread, the maps in
  a localization worker process), so localization latency (frame stamp to estimates, rendering
  included) and dropped frames are those of the chair on this machine.

Ground truth is the simulator's pose; every map lies in the world frame (see :mod:`.maps`), so
errors are plain distances in one frame. What the runtime records (``record_path``) is what
``robotstack navigate --record`` records, plus the true pose as ``/localizer/ground_truth``.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from robotstack.clock import NS_PER_S, Clock, ManualClock, MonotonicClock, WallClock
from robotstack.config import ConfigView
from robotstack.drivers.joyunit import SimNoise
from robotstack.drivers.joyunit.simulator import JoyUnitSimulator
from robotstack.drivers.joyunit.virtual import unique_channel
from robotstack.estimate import PoseEstimate, Status
from robotstack.geometry import Pose2D
from robotstack.plugins import PluginManager
from robotstack.runtime import run_description
from robotstack.runtime.assembly import build_runtime
from robotstack.runtime.demo.gaps import GapInjector
from robotstack.runtime.demo.settings import ODOMETRY_SOURCES, DemoSettings
from robotstack.runtime.navigation import NavigationRuntime
from robotstack.runtime.navigator import LocalizationStep, NavCommand, NavState
from robotstack.runtime.recorder import McapRecorder, Recorder
from robotstack.runtime.records import EstimateRecord
from robotstack.runtime.robot_config import RobotConfig, parse_robot_config
from robotstack.runtime.run_status import StatusSnapshot
from robotstack.selection.trace import StepTrace
from robotstack.sim.world import load_world
from robotstack.stereo import StereoFrame

#: The shared frame of the aligned maps (= the world frame of map 1's start).
MAP_FRAME = "map"
#: A run whose follower progress has not grown by this much (m) for ``STALL_S`` is stopped.
STALL_PROGRESS_M = 0.05
STALL_S = 20.0
#: Drive profile of the simulated Joy Unit.
PROFILE = "joyunit-x"
#: How often (s) a realtime drive's end conditions are checked.
REALTIME_CHECK_S = 0.1

#: Progress callback: (cycles done, cycles expected).
Progress = Callable[[int, int], None]


@dataclass
class FrameRecord:
    """What one localization step saw: true pose, each map's estimate, the selection."""

    stamp_ns: int
    truth: Pose2D
    estimates: dict[str, PoseEstimate]
    trace: StepTrace
    selected_pose: Pose2D | None
    odometry: Pose2D | None
    nav_state: str
    #: The true pose at a map estimate's own stamp, for the estimates older than the step.
    map_truths: dict[str, Pose2D] = field(default_factory=dict)


@dataclass
class RunResult:
    """A finished drive: per-frame records, the true path at every control cycle, the outcome."""

    condition_id: int
    map_names: tuple[str, ...]
    frames: list[FrameRecord] = field(default_factory=list)
    path_stamps_ns: list[int] = field(default_factory=list)
    path_xy: list[tuple[float, float]] = field(default_factory=list)
    completed: bool = False
    end_reason: str = ""
    sim_time_s: float = 0.0
    cycles: int = 0
    states: dict[str, int] = field(default_factory=dict)
    faults: list[str] = field(default_factory=list)
    log: list[str] = field(default_factory=list)
    reference_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    start_pose: Pose2D = field(default_factory=Pose2D.identity)
    realtime: bool = False
    localization_latency_ms: dict[str, float] = field(default_factory=dict)
    frames_dropped: int = 0
    #: What ``--inject-gaps`` injected (:mod:`.gaps`), or ``None``.
    injected: dict[str, Any] | None = None


def demo_config(
    settings: DemoSettings,
    condition_id: int,
    map_paths: Mapping[str, Path],
    *,
    reference_map: str,
    channel: str,
) -> RobotConfig:
    """The robot description of one drive (as a ``robot.toml`` would give it, checked by the
    same parser): Joy Unit on a ``virtual`` channel with the simulator peer, the simulated ZED2
    (one frame every ``frame_every`` control cycles, the run's sensor-noise seed) and its mount,
    the interoceptive localizer of ``settings.odometry`` (with the simulated IMU for
    ``wheel-gyro``) and one visual-sparse-map localizer per map (all in :data:`MAP_FRAME`), the
    selector, the route from ``reference_map``'s keyframes, the follower and the control loop."""
    fps = settings.control_hz / settings.frame_every
    plugin, odometry_name = ODOMETRY_SOURCES[settings.odometry]
    localizers: list[dict[str, object]] = [{"plugin": plugin, "name": odometry_name}]
    localizers += [
        {"plugin": "visual-sparse-map", "name": name, "frame": MAP_FRAME, "map": str(path)}
        for name, path in map_paths.items()
    ]
    data = {
        "robot": {"name": "demo"},
        "can": {"profile": PROFILE, "interface": "virtual", "channel": channel, "simulator": True},
        "camera": {
            "source": f"sim:{settings.world}?condition={condition_id}&fps={fps!r}"
            f"&resolution={settings.resolution}&seed={settings.run_seed + condition_id}",
            "mount": {
                "x_m": settings.mount_forward_m,
                "y_m": settings.mount_left_m,
                "z_m": settings.mount_height_m,
            },
        },
        "localizer": localizers,
        "imu": {"device": "sim" if plugin != "wheel-odometry" else "off"},
        "selector": settings.selector_table(),
        "route": {"map": reference_map},
        "follower": {
            "max_speed_m_s": settings.speed_m_s,
            "lookahead_m": settings.lookahead_m,
            "alpha_s": settings.alpha_s,
            "heading_threshold_rad": settings.heading_threshold_rad,
            "max_yaw_rate_rad_s": settings.max_yaw_rate_rad_s,
            "goal_tolerance_m": settings.goal_tolerance_m,
        },
        "control": {
            "rate_hz": settings.control_hz,
            "max_pose_age_s": settings.max_pose_age_s,
            "status_rate_hz": 4.0,
        },
    }
    return parse_robot_config(ConfigView(data, source="demo settings"), base_dir=Path.cwd())


def run_condition(
    settings: DemoSettings,
    condition_id: int,
    map_paths: Mapping[str, Path],
    *,
    reference_map: str,
    record_path: Path | None = None,
    progress: Progress | None = None,
    realtime: bool = False,
    realtime_priority: int | None = None,
) -> RunResult:
    """Drive the route under ``condition_id`` with every map of ``map_paths`` (see the module
    docstring: stepped, or ``realtime``, then with the runtime's SCHED_FIFO
    ``realtime_priority`` when given); the reference line is the keyframe line of
    ``reference_map``."""
    world = load_world(settings.world)
    route = settings.route(world)
    cfg = demo_config(
        settings,
        condition_id,
        map_paths,
        reference_map=reference_map,
        channel=unique_channel("demo"),
    )
    clock: Clock = MonotonicClock() if realtime else ManualClock(0)
    start = route.pose_at(0.0)
    recorder = (
        McapRecorder(record_path, clock=clock, wall_clock=WallClock())
        if record_path is not None
        else None
    )
    try:
        runtime = build_runtime(
            cfg,
            clock,
            recorder=recorder,
            manager=PluginManager(autoload=False, environ={}),
            localization="process" if realtime else "thread",
            realtime_priority=realtime_priority if realtime else None,
            sim_start=start,
            sim_noise=SimNoise.realistic() if settings.odometry_noise else None,
            sim_seed=settings.run_seed + condition_id,
        )
        if recorder is not None:
            route_line = runtime.navigator.follower.line.points_m
            for described in run_description.describe(cfg, route_line, clock.now_ns()):
                recorder.record(described)
    except BaseException:
        if recorder is not None:
            recorder.close()
        raise
    simulator = runtime.drive.simulator
    assert simulator is not None
    injector = _inject_gaps(settings, condition_id, runtime, tuple(map_paths), route.length_m)
    line = runtime.navigator.follower.line
    result = RunResult(
        condition_id,
        tuple(map_paths),
        reference_xy=np.asarray(line.points_m),
        start_pose=start,
        realtime=realtime,
    )
    drive = _Drive(
        settings,
        length_m=route.length_m,
        result=result,
        runtime=runtime,
        simulator=simulator,
        progress=progress,
    )
    runtime.control.observers.append(drive)
    try:
        if realtime:
            drive.run_realtime()
        else:
            assert isinstance(clock, ManualClock)
            drive.run_stepped(clock)
    finally:
        summary = runtime.close()
    result.localization_latency_ms = summary.localization_latency_ms
    result.frames_dropped = summary.frames_skipped
    if injector is not None:
        result.injected = {
            "common_stretches_s": [[round(a, 3), round(b, 3)] for a, b in injector.common],
            "common_steps": injector.common_steps,
            "maps": injector.counts,
        }
    result.sim_time_s = result.cycles * runtime.control.period_ns / NS_PER_S
    result.log.append(f"{result.sim_time_s:8.2f} s  end: {result.end_reason}")
    if progress is not None:
        progress(drive.expected_cycles, drive.expected_cycles)
    return result


def _inject_gaps(
    settings: DemoSettings,
    condition_id: int,
    runtime: NavigationRuntime,
    map_names: tuple[str, ...],
    length_m: float,
) -> GapInjector | None:
    """With ``settings.inject_gaps``: wrap the runtime's map localizers in a
    :class:`GapInjector` (seeded by the drive's seed) and return it."""
    if not settings.inject_gaps:
        return None
    loop = runtime.localization
    injector = GapInjector(
        loop.localizer,
        map_names,
        seed=settings.run_seed + condition_id,
        frame_period_s=settings.frame_period_s,
        max_age_s=settings.selector_max_age_s,
        warmup_s=warmup_s(settings),
        horizon_s=time_limit_s(settings, length_m),
    )
    loop.localizer = injector
    return injector


def warmup_s(settings: DemoSettings) -> float:
    """The selector's warm-up (s): w + 1 frames before it has a valid output."""
    return (settings.window + 1) / settings.camera_hz


def time_limit_s(settings: DemoSettings, length_m: float) -> float:
    """A drive not at the goal after this long (s) is stopped as not completed."""
    return warmup_s(settings) + settings.timeout_factor * length_m / settings.speed_m_s + 10.0


class _Drive:
    """One drive's record (a :class:`~robotstack.runtime.control_loop.LoopObserver`: called in
    the control loop's thread) and its end conditions: goal reached with the wheels stopped,
    the time limit, or no progress for :data:`STALL_S`."""

    def __init__(
        self,
        settings: DemoSettings,
        *,
        length_m: float,
        result: RunResult,
        runtime: NavigationRuntime,
        simulator: JoyUnitSimulator,
        progress: Progress | None,
    ) -> None:
        self.settings = settings
        self.result = result
        self.runtime = runtime
        self.simulator = simulator
        self.progress = progress
        self.recording: Recorder | None = runtime.recording
        self.warmup_s = warmup_s(settings)
        self.limit_s = time_limit_s(settings, length_m)
        self.expected_cycles = math.ceil(
            (self.warmup_s + length_m / settings.speed_m_s) * settings.control_hz
        )
        self.stall_cycles = round(STALL_S * settings.control_hz)
        self.best_progress = 0.0
        self.best_cycle = 0
        self.last_state: str | None = None
        self.last_command: NavCommand | None = None
        self.origin_ns = 0  # the drive's start on the clock (log times are from it)
        self._path_yaw: list[float] = []

    # -- observer (control thread) ---------------------------------------------------------

    def _truth_at(self, now_ns: int, stamp_ns: int) -> Pose2D:
        """The simulator's pose the renderer saw for a frame stamped ``stamp_ns``: its state
        at the last control cycle at or before the stamp (now: the current one)."""
        stamps = self.result.path_stamps_ns
        if stamp_ns >= now_ns or not stamps:
            return self.simulator.ground_truth
        i = bisect.bisect_right(stamps, stamp_ns) - 1
        x, y = self.result.path_xy[max(i, 0)]
        return Pose2D(x, y, self._path_yaw[max(i, 0)])

    def on_step(self, now_ns: int, step: LocalizationStep, frame: StereoFrame) -> None:
        truth = self._truth_at(now_ns, step.stamp_ns)
        odometry = step.odometry.pose if step.odometry is not None else None
        estimates = {n: e for n, e in step.estimates.items() if n in self.result.map_names}
        record = FrameRecord(
            stamp_ns=step.stamp_ns,
            truth=truth,
            estimates=estimates,
            trace=step.selection.trace,
            selected_pose=step.selection.pose,
            odometry=odometry,
            nav_state=self.last_state or "",
            map_truths={
                n: self._truth_at(now_ns, e.stamp_ns)
                for n, e in estimates.items()
                if e.stamp_ns < step.stamp_ns
            },
        )
        self.result.frames.append(record)
        _log_events(self.result, record)
        if self.recording is not None:
            truth_estimate = PoseEstimate(
                step.stamp_ns, "ground_truth", MAP_FRAME, Status.OK, truth
            )
            self.recording.record(EstimateRecord(now_ns, truth_estimate))

    def on_cycle(self, now_ns: int, command: NavCommand) -> None:
        result = self.result
        truth = self.simulator.ground_truth
        result.path_stamps_ns.append(now_ns)
        result.path_xy.append((truth.x, truth.y))
        self._path_yaw.append(truth.yaw)
        state = command.state.value
        result.states[state] = result.states.get(state, 0) + 1
        if state != self.last_state:
            t_s = (now_ns - self.origin_ns) / NS_PER_S
            result.log.append(f"{t_s:8.2f} s  navigator: {state} ({command.reason})")
            self.last_state = state
        fault = self.runtime.drive.driver.fault
        if fault is not None and fault not in result.faults:
            result.faults.append(fault)
            result.log.append(f"{(now_ns - self.origin_ns) / NS_PER_S:8.2f} s  FAULT {fault}")
        follower = self.runtime.navigator.follower
        if follower.progress_m > self.best_progress + STALL_PROGRESS_M:
            self.best_progress, self.best_cycle = follower.progress_m, result.cycles
        result.cycles += 1
        self.last_command = command

    # -- end conditions --------------------------------------------------------------------

    def ended(self, now_ns: int) -> bool:
        """Whether the drive is over at ``now_ns`` (``result.end_reason`` says why)."""
        now_ns -= self.origin_ns
        result, command = self.result, self.last_command
        if command is None:
            return False
        stopped = max(abs(w) for w in self.simulator.wheel_speeds_m_s) < 0.01
        if command.state is NavState.GOAL_REACHED and stopped:
            result.completed, result.end_reason = True, "goal reached"
            return True
        now_s = now_ns / NS_PER_S
        if now_s > self.limit_s:
            result.end_reason = f"timeout after {now_s:.1f} s"
            return True
        if now_s > self.warmup_s + 5.0 and result.cycles - self.best_cycle > self.stall_cycles:
            follower = self.runtime.navigator.follower
            result.end_reason = (
                f"no progress for {STALL_S:g} s at {follower.progress_m:.2f} m "
                f"(last state {self.last_state}: {command.reason})"
            )
            return True
        return False

    def run_stepped(self, clock: ManualClock) -> None:
        """Step the runtime's loops cycle by cycle on ``clock`` until :meth:`ended`."""
        control, localization = self.runtime.control, self.runtime.localization
        period_ns = control.period_ns
        frame_every = self.settings.frame_every
        cycle = 0
        while True:
            now = cycle * period_ns
            clock.set(now)
            control.sense(now)
            if cycle % frame_every == 0:
                localization.step()
            control.act(now)
            cycle += 1
            if self.progress is not None and cycle % frame_every == 0:
                self.progress(min(cycle, self.expected_cycles - 1), self.expected_cycles)
            if self.ended(now):
                return

    def run_realtime(self) -> None:
        """Run the runtime's threads (``NavigationRuntime.run``, with its real-time priorities
        when the runtime has one) until :meth:`ended` or the runtime stops by itself."""
        runtime = self.runtime
        self.origin_ns = runtime.clock.now_ns()
        runtime.run(status_period_s=REALTIME_CHECK_S, on_status=self._check)
        if self.result.end_reason:
            return
        command = self.last_command
        if runtime.stop_reason == "goal reached" and command is not None:
            # the runtime's own stop at the goal: the ramp ran to the disable frames
            self.result.completed = command.state is NavState.GOAL_REACHED
            self.result.end_reason = "goal reached"
        elif not self.ended(runtime.clock.now_ns()):
            self.result.end_reason = f"runtime stopped: {runtime.stop_reason}"

    def _check(self, status: StatusSnapshot) -> None:
        """The run loop's status callback: progress, and the end conditions."""
        if self.progress is not None:
            self.progress(min(status.cycles, self.expected_cycles - 1), self.expected_cycles)
        if not self.result.end_reason and self.ended(status.stamp_ns):
            self.runtime.request_stop(self.result.end_reason)


def _log_events(result: RunResult, record: FrameRecord) -> None:
    """Selector set changes of this step, for run.log."""
    for name, m in record.trace.maps.items():
        if m.event:
            stamp_s = record.stamp_ns / NS_PER_S
            result.log.append(f"{stamp_s:8.2f} s  {name}: {m.event}")
