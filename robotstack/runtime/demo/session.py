"""One closed-loop drive of the demo: the route under one condition, all maps, the selector.

Deterministic, on a :class:`ManualClock`. Each control cycle (``1 / control_hz``):

1. ``JoyUnitSimulator.step(now)``: the true chair kinematics (motor lag, acceleration limits,
   seeded wheel-radius error, slip and encoder noise) up to now; feedback frames go out on the
   python-can virtual bus;
2. the driver reads them (``poll``), the navigator integrates them into wheel odometry;
3. every ``frame_every`` cycles a stereo pair is rendered at the simulator's TRUE pose under the
   running condition and the navigator runs one localization step (front end once, every map,
   one selector step, the map→odom correction);
4. ``navigator.command(now)`` → ``driver.set_velocity`` → ``driver.tick(now)`` sends the command
   frame through the velocity smoother and the safety supervisor; the simulator reacts next cycle.

Localization is taken as instantaneous in simulated time (the frame is processed at its own
stamp); on the chair the runtime's odometry propagation carries the pose over the latency.
Ground truth is the simulator's pose; every map lies in the world frame (see :mod:`.maps`), so
errors are plain distances in one frame. The wiring is :mod:`robotstack.runtime.assembly`'s,
from a :class:`RobotConfig` built by :func:`demo_config`; only the simulator peer is made here,
with drive noise.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from robotstack.clock import NS_PER_S, ManualClock
from robotstack.config import ConfigView
from robotstack.drivers.joyunit import SimNoise
from robotstack.drivers.joyunit.virtual import unique_channel
from robotstack.estimate import PoseEstimate, Status
from robotstack.geometry import Pose2D
from robotstack.plugins import PluginManager
from robotstack.runtime.assembly import (
    build_drive,
    build_follower,
    build_navigator,
    build_pipeline,
    build_selector,
    control_period_ns,
    load_reference_line,
)
from robotstack.runtime.demo.settings import DemoSettings
from robotstack.runtime.navigator import NavState
from robotstack.runtime.recorder import (
    McapRecorder,
    NullRecorder,
    Recorder,
    can_frame_listener,
)
from robotstack.runtime.robot_config import RobotConfig, parse_robot_config
from robotstack.selection.trace import StepTrace
from robotstack.sim.renderer import StereoRenderer
from robotstack.sim.world import load_world

ODOMETRY_NAME = "wheel-odometry"
#: The shared frame of the aligned maps (= the world frame of map 1's start).
MAP_FRAME = "map"
#: A run whose follower progress has not grown by this much (m) for ``STALL_S`` is stopped.
STALL_PROGRESS_M = 0.05
STALL_S = 20.0
#: Drive profile of the simulated Joy Unit.
PROFILE = "joyunit-x"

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


def demo_config(
    settings: DemoSettings,
    condition_id: int,
    map_paths: Mapping[str, Path],
    *,
    reference_map: str,
    channel: str,
) -> RobotConfig:
    """The robot description of one drive (as a ``robot.toml`` would give it, checked by the
    same parser): Joy Unit on a ``virtual`` channel, the simulated ZED2 and its mount, wheel
    odometry and one visual-sparse-map localizer per map (all in :data:`MAP_FRAME`), the
    selector, the route from ``reference_map``'s keyframes, the follower and the control loop."""
    localizers: list[dict[str, object]] = [{"plugin": "wheel-odometry", "name": ODOMETRY_NAME}]
    localizers += [
        {"plugin": "visual-sparse-map", "name": name, "frame": MAP_FRAME, "map": str(path)}
        for name, path in map_paths.items()
    ]
    data = {
        "robot": {"name": "demo"},
        "can": {"profile": PROFILE, "interface": "virtual", "channel": channel, "simulator": True},
        "camera": {
            "source": f"sim:{settings.world}?condition={condition_id}",
            "mount": {
                "x_m": settings.mount_forward_m,
                "y_m": settings.mount_left_m,
                "z_m": settings.mount_height_m,
            },
        },
        "localizer": localizers,
        "selector": {
            "window": settings.window,
            "alpha": settings.alpha,
            "e_th_m": settings.e_th_m,
            # a map estimate is stamped at its frame, the step's stamp: it is never older
            "max_age_s": max(0.2, 1.5 / settings.camera_hz),
        },
        "route": {"map": reference_map},
        "follower": {
            "max_speed_mps": settings.speed_mps,
            "lookahead_m": settings.lookahead_m,
            "alpha_s": settings.alpha_s,
            "heading_threshold_rad": settings.heading_threshold_rad,
            "max_yaw_rate_radps": settings.max_yaw_rate_radps,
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
) -> RunResult:
    """Drive the route under ``condition_id`` with every map of ``map_paths`` (see the module
    docstring); the reference line is the keyframe line of ``reference_map``."""
    world = load_world(settings.world)
    route = settings.route(world)
    condition = world.condition(condition_id)
    channel = unique_channel("demo")
    cfg = demo_config(
        settings, condition_id, map_paths, reference_map=reference_map, channel=channel
    )
    assert cfg.camera.mount is not None
    renderer = StereoRenderer(
        world,
        resolution=settings.resolution,
        mount=cfg.camera.mount.T_base_cam(),
        seed=settings.run_seed + condition_id,
    )
    period_ns = control_period_ns(cfg)
    clock = ManualClock(0)
    start = route.pose_at(0.0)
    # the simulator peer with realistic drive imperfections, stepped explicitly each cycle
    drive = build_drive(
        cfg,
        clock,
        sim_start=start,
        sim_noise=SimNoise.realistic() if settings.odometry_noise else None,
        sim_seed=settings.run_seed + condition_id,
    )
    simulator = drive.simulator
    assert simulator is not None
    limits = drive.limits
    driver = drive.driver
    pipeline = build_pipeline(cfg, clock, PluginManager(autoload=False, environ={}))
    line = load_reference_line(cfg)
    follower = build_follower(cfg, line)
    navigator = build_navigator(
        cfg,
        pipeline=pipeline,
        selector=build_selector(cfg, pipeline),
        follower=follower,
        limits=limits,
    )
    map_names = tuple(map_paths)
    recorder: Recorder = McapRecorder(record_path) if record_path is not None else NullRecorder()
    if record_path is not None:
        driver.add_frame_listener(can_frame_listener(recorder))  # raw CAN, both directions
    result = RunResult(condition_id, map_names, reference_xy=np.asarray(line.points_m))
    result.start_pose = start
    warmup_s = (settings.window + 1) / settings.camera_hz
    limit_s = warmup_s + settings.timeout_factor * route.length_m / settings.speed_mps + 10.0
    expected_cycles = math.ceil(
        (warmup_s + route.length_m / settings.speed_mps) * settings.control_hz
    )
    stall_cycles = round(STALL_S * settings.control_hz)
    best_progress, best_cycle = 0.0, 0
    last_state: str | None = None
    try:
        cycle = 0
        while True:
            now = cycle * period_ns
            clock.set(now)
            simulator.step(now)
            driver.poll()
            for sample in driver.take_feedback():
                navigator.on_wheel_feedback(sample.stamp_ns, sample)
            if cycle % settings.frame_every == 0:
                truth = simulator.ground_truth
                frame = renderer.render(truth, condition, stamp_ns=now, sequence=len(result.frames))
                step = navigator.on_frame(now, frame)
                odometry = step.odometry.pose if step.odometry is not None else None
                record = FrameRecord(
                    stamp_ns=now,
                    truth=truth,
                    estimates={n: e for n, e in step.estimates.items() if n in map_names},
                    trace=step.selection.trace,
                    selected_pose=step.selection.pose,
                    odometry=odometry,
                    nav_state=last_state or "",
                )
                result.frames.append(record)
                _log_events(result, record)
                recorder.image(frame)
                for estimate in step.estimates.values():
                    recorder.estimate(estimate)
                recorder.estimate(PoseEstimate(now, "ground_truth", MAP_FRAME, Status.OK, truth))
                recorder.selection(now, _selection_record(record))
                if odometry is not None:
                    recorder.transforms(now, MAP_FRAME, navigator.map_to_odom, odometry)
            command = navigator.command(now)
            driver.set_velocity(command.v_mps, command.omega_radps)
            tick = driver.tick(now)
            recorder.command(
                now, (command.v_mps, command.omega_radps), (tick.v_m_s, tick.omega_rad_s)
            )
            truth = simulator.ground_truth
            result.path_stamps_ns.append(now)
            result.path_xy.append((truth.x, truth.y))
            state = command.state.value
            result.states[state] = result.states.get(state, 0) + 1
            if state != last_state:
                result.log.append(f"{now / NS_PER_S:8.2f} s  navigator: {state} ({command.reason})")
                recorder.diagnostic(now, f"navigator: {state} ({command.reason})", fault=False)
                last_state = state
            if driver.fault is not None and driver.fault not in result.faults:
                result.faults.append(driver.fault)
                result.log.append(f"{now / NS_PER_S:8.2f} s  FAULT {driver.fault}")
                recorder.diagnostic(now, driver.fault, fault=True)
            if follower.progress_m > best_progress + STALL_PROGRESS_M:
                best_progress, best_cycle = follower.progress_m, cycle
            cycle += 1
            if progress is not None and cycle % settings.frame_every == 0:
                progress(min(cycle, expected_cycles - 1), expected_cycles)
            stopped = max(abs(w) for w in simulator.wheel_speeds_m_s) < 0.01
            if command.state is NavState.GOAL_REACHED and stopped:
                result.completed, result.end_reason = True, "goal reached"
                break
            if now / NS_PER_S > limit_s:
                result.end_reason = f"timeout after {now / NS_PER_S:.1f} s"
                break
            if now / NS_PER_S > warmup_s + 5.0 and cycle - best_cycle > stall_cycles:
                result.end_reason = (
                    f"no progress for {STALL_S:g} s at {follower.progress_m:.2f} m "
                    f"(last state {state}: {command.reason})"
                )
                break
        result.cycles = cycle
        result.sim_time_s = cycle * period_ns / NS_PER_S
        result.log.append(f"{result.sim_time_s:8.2f} s  end: {result.end_reason}")
        if progress is not None:
            progress(expected_cycles, expected_cycles)
    finally:
        recorder.close()
        drive.close()
    return result


def _log_events(result: RunResult, record: FrameRecord) -> None:
    """Selector set changes of this step, for run.log."""
    for name, m in record.trace.maps.items():
        if m.event:
            stamp_s = record.stamp_ns / NS_PER_S
            result.log.append(f"{stamp_s:8.2f} s  {name}: {m.event}")


def _selection_record(record: FrameRecord) -> dict[str, object]:
    trace = record.trace
    return {
        "status": trace.status.value,
        "selected": trace.selected,
        "valid": list(trace.valid),
        "v": {name: m.v for name, m in trace.maps.items()},
    }
