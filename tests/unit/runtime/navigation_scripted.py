"""Shared pieces of the runtime tests: scripted map localizers that report the Joy Unit
simulator's true pose (plus a per-map offset, or LOST), a tiny stereo source stamped by the test's
clock, and a robot file on a fresh virtual channel with a straight 20 m route."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np

from robotstack import hookimpl
from robotstack.clock import Clock, ManualClock
from robotstack.drivers.joyunit.virtual import unique_channel
from robotstack.estimate import PoseEstimate, Status
from robotstack.geometry import Pose2D
from robotstack.localizer_contract import (
    STEREO_FRAME,
    LocalizerContext,
    LocalizerKind,
    LocalizerSpec,
    RegisterLocalizer,
)
from robotstack.plugins import PluginManager
from robotstack.runtime import assembly
from robotstack.runtime.navigation import NavigationRuntime
from robotstack.runtime.recorder import Recorder
from robotstack.runtime.robot_config import RobotConfig, load_robot_config
from robotstack.stereo import StereoCalibration, StereoFrame

PERIOD_NS = 20_000_000  # 50 Hz control
CALIBRATION = StereoCalibration(width=8, height=4, fx=4.0, fy=4.0, cx=4.0, cy=2.0, baseline_m=0.12)


class World:
    """What the scripted maps see: ``truth()`` (the simulator's pose), LOST and INITIALIZING
    maps, sideways offsets (m) per map."""

    def __init__(self) -> None:
        self.reset(Pose2D.identity)

    def reset(self, truth: Callable[[], Pose2D]) -> None:
        self.truth = truth
        self.lost: set[str] = set()
        self.initializing: set[str] = set()
        self.offset_m: dict[str, float] = {}


WORLD = World()


class ScriptedMap:
    def __init__(self, spec: LocalizerSpec, context: LocalizerContext) -> None:
        self.name = spec.name
        self.frame = "map"

    def update(self, stamp_ns: int, inputs: Mapping[str, object]) -> PoseEstimate:
        assert isinstance(inputs[STEREO_FRAME], StereoFrame)
        if self.name in WORLD.lost:
            return PoseEstimate.lost(stamp_ns, self.name, self.frame, "scripted loss")
        if self.name in WORLD.initializing:
            return PoseEstimate(
                stamp_ns, self.name, self.frame, Status.INITIALIZING, error="relocalizing"
            )
        truth = WORLD.truth()
        pose = Pose2D(truth.x, truth.y + WORLD.offset_m.get(self.name, 0.0), truth.yaw)
        return PoseEstimate(stamp_ns, self.name, self.frame, Status.OK, pose)

    def reset(self, initial_pose: Pose2D | None = None) -> None:
        pass


class ImageEcho:
    """Reports the mean brightness of the left and right images as x and y: shows that a frame
    crossed a process boundary intact."""

    def __init__(self, spec: LocalizerSpec, context: LocalizerContext) -> None:
        self.name = spec.name
        self.frame = "map"

    def update(self, stamp_ns: int, inputs: Mapping[str, object]) -> PoseEstimate:
        frame = inputs[STEREO_FRAME]
        assert isinstance(frame, StereoFrame)
        pose = Pose2D(float(frame.left.mean()), float(frame.right.mean()), 0.0)
        return PoseEstimate(stamp_ns, self.name, self.frame, Status.OK, pose, quality=0.5)

    def reset(self, initial_pose: Pose2D | None = None) -> None:
        pass


@hookimpl
def robotstack_register_localizers(register: RegisterLocalizer) -> None:
    """This module is a plugin: ``scripted-map`` and ``image-echo``."""
    for name, factory in (("scripted-map", ScriptedMap), ("image-echo", ImageEcho)):
        register(name, factory, kind=LocalizerKind.MAP, inputs=(STEREO_FRAME,), description=name)


#: Plugin modules of the runtime tests (also for a worker process: it imports them by name).
PLUGIN_MODULES = {
    "wheel-odometry": "robotstack.localizers.wheel_odometry",
    "scripted": "navigation_scripted",
}


class TickSource:
    """Tiny frames stamped with the clock's now; ``end()`` makes it end, ``fail`` raise."""

    calibration = CALIBRATION

    def __init__(self, clock: Clock) -> None:
        self.clock = clock
        self.sequence = 0
        self.ended = False
        self.fail: Exception | None = None
        self.closed = False

    def read(self) -> StereoFrame | None:
        if self.fail is not None:
            raise self.fail
        if self.ended or self.closed:
            return None
        self.sequence += 1
        image = np.zeros((CALIBRATION.height, CALIBRATION.width), np.uint8)
        return StereoFrame(self.clock.now_ns(), image, image, CALIBRATION, self.sequence)

    def close(self) -> None:
        self.closed = True


def write_config(
    directory: Path,
    *,
    maps: tuple[str, ...] = ("map1", "map2"),
    simulator: bool = True,
    extra: str = "",
) -> Path:
    """A robot file: Joy Unit simulator on a fresh virtual channel, wheel odometry, scripted
    maps, a straight route along +x from the origin."""
    route = directory / "route.csv"
    route.write_text("x,y\n" + "".join(f"{0.5 * i},0\n" for i in range(41)))
    localizers = "".join(
        f'[[localizer]]\nplugin = "scripted-map"\nname = "{name}"\n\n' for name in maps
    )
    path = directory / "robot.toml"
    path.write_text(
        f"""
[robot]
name = "test"
[can]
interface = "virtual"
channel = "{unique_channel("nav-test")}"
simulator = {str(simulator).lower()}
[camera]
source = "sim:office"
[[localizer]]
plugin = "wheel-odometry"
name = "wheel-odometry"

{localizers}
[selector]
window = 3
max_age_s = 0.2
[route]
file = "route.csv"
[follower]
max_speed_m_s = 0.5
[control]
rate_hz = 50.0
max_pose_age_s = 0.3
{extra}
"""
    )
    return path


def manager() -> PluginManager:
    """Built-in wheel odometry and this module's localizers, nothing autoloaded."""
    return PluginManager(autoload=False, builtins=PLUGIN_MODULES)


def build(
    cfg: RobotConfig,
    clock: Clock,
    truth: Callable[[], Pose2D] | None = None,
    *,
    recorder: Recorder | None = None,
) -> tuple[NavigationRuntime, TickSource]:
    """The runtime with a :class:`TickSource` (and ``recorder``); the scripted maps see
    ``truth()``, by default the simulator peer's ground truth."""
    line = assembly.load_reference_line(cfg)
    drive = assembly.build_drive(cfg, clock, sim_start=assembly.start_pose(cfg, line))
    simulator = drive.simulator
    if truth is None:
        assert simulator is not None
        truth = lambda: simulator.ground_truth  # noqa: E731
    WORLD.reset(truth)
    pipeline = assembly.build_pipeline(cfg, clock, manager())
    navigator = assembly.build_navigator(
        cfg,
        pipeline=pipeline,
        selector=assembly.build_selector(cfg, pipeline),
        follower=assembly.build_follower(cfg, line),
        limits=drive.limits,
    )
    source = TickSource(clock)
    runtime = NavigationRuntime(
        navigator=navigator,
        drive=drive,
        source=source,
        clock=clock,
        period_ns=assembly.control_period_ns(cfg),
        recorder=recorder,
    )
    return runtime, source


def load(directory: Path, **kwargs: object) -> RobotConfig:
    """:func:`write_config` then load it."""
    return load_robot_config(write_config(directory, **kwargs), environ={})  # type: ignore[arg-type]


def run(
    runtime: NavigationRuntime,
    clock: ManualClock,
    cycles: int,
    *,
    frame_every: int = 5,
    camera: bool = True,
) -> list:  # type: ignore[type-arg]
    """``cycles`` control cycles on the manual clock, a camera step every ``frame_every``."""
    commands = []
    for i in range(cycles):
        clock.advance(PERIOD_NS)
        commands.append(runtime.control.step(clock.now_ns()))
        if camera and i % frame_every == 0:
            runtime.localization.step()
    return commands
