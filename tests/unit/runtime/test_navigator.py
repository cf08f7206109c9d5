"""The navigation core with scripted localizers: follows when localized, stops within one control
cycle when localization is lost, all maps are invalid, the camera or the odometry goes silent."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pytest

from robotstack import hookimpl
from robotstack.clock import ManualClock
from robotstack.control.follower import FollowerParams, WaypointFollower
from robotstack.control.reference_line import ReferenceLine
from robotstack.estimate import ODOM_FRAME, PoseEstimate, Status
from robotstack.geometry import Pose2D
from robotstack.localizer_contract import (
    STEREO_FRAME,
    WHEEL_ODOMETRY,
    LocalizerContext,
    LocalizerKind,
    LocalizerSpec,
    RegisterLocalizer,
)
from robotstack.plugins import PluginManager
from robotstack.runtime.navigator import Navigator, NavState
from robotstack.runtime.pipeline import LocalizationPipeline
from robotstack.selection.params import SelectorParams
from robotstack.selection.selector import MapSelector

PERIOD_NS = 20_000_000  # 50 Hz control
FRAME_EVERY = 5  # 10 Hz camera


class World:
    """The truth the scripted localizers read: the robot moves along +x at 0.5 m/s."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.x = 0.0
        self.lost: set[str] = set()
        self.map_offset: dict[str, float] = {}
        self.odom_bias_y = 0.3  # odometry frame differs from the map frame


WORLD = World()


class ScriptedMap:
    def __init__(self, spec: LocalizerSpec, context: LocalizerContext) -> None:
        self.name = spec.name
        self.frame = "map"

    def update(self, stamp_ns: int, inputs: Mapping[str, object]) -> PoseEstimate:
        assert STEREO_FRAME in inputs
        if self.name in WORLD.lost:
            return PoseEstimate.lost(stamp_ns, self.name, self.frame, "scripted loss")
        pose = Pose2D(WORLD.x + WORLD.map_offset.get(self.name, 0.0), 0.0, 0.0)
        return PoseEstimate(stamp_ns, self.name, self.frame, Status.OK, pose)

    def reset(self, initial_pose: Pose2D | None = None) -> None:
        pass


class ScriptedOdometry:
    def __init__(self, spec: LocalizerSpec, context: LocalizerContext) -> None:
        self.name = spec.name
        self.frame = ODOM_FRAME

    def update(self, stamp_ns: int, inputs: Mapping[str, object]) -> PoseEstimate:
        x = float(inputs[WHEEL_ODOMETRY])  # type: ignore[arg-type]
        return PoseEstimate(
            stamp_ns, self.name, self.frame, Status.OK, Pose2D(x, WORLD.odom_bias_y, 0.0)
        )

    def reset(self, initial_pose: Pose2D | None = None) -> None:
        pass


class Scripted:
    @hookimpl
    def robotstack_register_localizers(self, register: RegisterLocalizer) -> None:
        register(
            "scripted-map",
            ScriptedMap,
            kind=LocalizerKind.MAP,
            inputs=(STEREO_FRAME,),
            description="",
        )
        register(
            "scripted-odom",
            ScriptedOdometry,
            kind=LocalizerKind.INTEROCEPTIVE,
            inputs=(WHEEL_ODOMETRY,),
            description="",
        )


@pytest.fixture
def setup() -> tuple[Navigator, ManualClock]:
    WORLD.reset()
    manager = PluginManager(autoload=False, builtins={})
    manager.register(Scripted(), name="scripted")
    specs = [LocalizerSpec(name=n, plugin="scripted-map") for n in ("map1", "map2", "map3")]
    specs.append(LocalizerSpec(name="odom", plugin="scripted-odom"))
    clock = ManualClock(1_000_000_000)
    pipeline = LocalizationPipeline(
        manager=manager, specs=specs, context=LocalizerContext(clock=clock)
    )
    line = ReferenceLine.from_points(np.array([[i * 0.5, 0.0] for i in range(60)]))
    navigator = Navigator(
        pipeline=pipeline,
        selector=MapSelector(["map1", "map2", "map3"], SelectorParams(window=3, max_age_s=0.2)),
        follower=WaypointFollower(line, FollowerParams(max_speed_m_s=0.5)),
        max_pose_age_s=0.3,
        max_odom_age_s=0.1,
    )
    return navigator, clock


def _run(
    navigator: Navigator,
    clock: ManualClock,
    cycles: int,
    *,
    camera: bool = True,
    odometry: bool = True,
) -> list:  # type: ignore[type-arg]
    commands = []
    for i in range(cycles):
        clock.advance(PERIOD_NS)
        now = clock.now_ns()
        WORLD.x += 0.5 * PERIOD_NS / 1e9
        if odometry:
            navigator.on_wheel_feedback(now, WORLD.x)
        if camera and i % FRAME_EVERY == 0:
            navigator.on_frame(now, object())
        commands.append(navigator.command(now))
    return commands


def test_follows_once_selector_warmed_up_and_corrects_odom_frame(setup) -> None:  # type: ignore[no-untyped-def]
    navigator, clock = setup
    commands = _run(navigator, clock, 40)
    assert commands[0].state is NavState.NOT_LOCALIZED and commands[0].v_m_s == 0.0
    assert commands[-1].state is NavState.FOLLOWING and commands[-1].v_m_s > 0.0
    pose = commands[-1].pose
    assert pose is not None
    assert abs(pose.y) < 1e-9  # map→odom correction removed the odometry frame's offset
    assert abs(pose.x - WORLD.x) < 0.02


def test_lost_localization_stops_within_one_cycle(setup) -> None:  # type: ignore[no-untyped-def]
    navigator, clock = setup
    _run(navigator, clock, 40)
    WORLD.lost = {"map1", "map2", "map3"}
    # the next frame arrives on the next cycle (index 0 of the run) and the command stops at once
    commands = _run(navigator, clock, 1)
    assert commands[0].v_m_s == 0.0 and commands[0].state is NavState.NOT_LOCALIZED
    assert "no_valid_map" in commands[0].reason


def test_one_lost_map_does_not_stop(setup) -> None:  # type: ignore[no-untyped-def]
    navigator, clock = setup
    _run(navigator, clock, 40)
    WORLD.lost = {"map1"}
    commands = _run(navigator, clock, 20)
    assert all(c.state is NavState.FOLLOWING for c in commands)
    assert navigator.last_step is not None and navigator.last_step.selection.selected != "map1"


def test_camera_silence_stops_after_pose_age(setup) -> None:  # type: ignore[no-untyped-def]
    navigator, clock = setup
    _run(navigator, clock, 40)
    commands = _run(navigator, clock, 30, camera=False)
    stale = [i for i, c in enumerate(commands) if c.state is NavState.POSE_STALE]
    assert stale and all(c.v_m_s == 0.0 for c in commands[stale[0] :])
    # 0.3 s max age at 20 ms cycles: stopped no later than the 16th silent cycle
    assert stale[0] <= 16


def test_odometry_silence_stops(setup) -> None:  # type: ignore[no-untyped-def]
    navigator, clock = setup
    _run(navigator, clock, 40)
    commands = _run(navigator, clock, 10, odometry=False)
    assert commands[-1].state is NavState.ODOMETRY_STALE and commands[-1].v_m_s == 0.0


def test_wrong_map_excluded_and_others_keep_driving(setup) -> None:  # type: ignore[no-untyped-def]
    navigator, clock = setup
    _run(navigator, clock, 40)
    WORLD.map_offset["map2"] = 1.5  # map2 jumps 1.5 m: disagrees with map1 and map3
    commands = _run(navigator, clock, 30)
    assert navigator.selector.valid == ("map1", "map3")
    assert all(c.v_m_s > 0 for c in commands[5:])


def test_odometry_history_is_published_bounded_and_never_mutated(setup) -> None:  # type: ignore[no-untyped-def]
    navigator, clock = setup
    _run(navigator, clock, 10, camera=False)
    seen = navigator.odometry_history
    assert len(seen) == 10 and seen[-1] is navigator.last_odometry
    _run(navigator, clock, 200, camera=False)  # 4 s at 50 Hz, history 2 s
    assert len(seen) == 10  # a reader's snapshot stays as it was
    history = navigator.odometry_history
    stamps = [e.stamp_ns for e in history]
    assert stamps == sorted(stamps) and history[-1] is navigator.last_odometry
    # the last 2 s, and the newest estimate before them
    assert stamps[1] > stamps[-1] - 2_000_000_000 >= stamps[0]


def test_select_leaves_the_correction_to_apply(setup) -> None:  # type: ignore[no-untyped-def]
    navigator, clock = setup
    _run(navigator, clock, 40)
    assert navigator.command(clock.now_ns()).state is NavState.FOLLOWING
    WORLD.lost = {"map1", "map2", "map3"}
    clock.advance(PERIOD_NS)
    now = clock.now_ns()
    navigator.on_wheel_feedback(now, WORLD.x)
    before = navigator.last_step
    step = navigator.select(now, navigator.localize(now, object()))
    assert not step.selection.ok
    # selected, not taken: the last correction still drives the chair
    assert navigator.last_step is before
    assert navigator.command(now).state is NavState.FOLLOWING
    assert navigator.apply(step) is step and navigator.last_step is step
    assert navigator.command(now).state is NavState.NOT_LOCALIZED
