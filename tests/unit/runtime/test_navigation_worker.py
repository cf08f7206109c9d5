"""Localization in a worker process: frames cross through shared memory intact, estimates come
back by localizer name, a worker that cannot start says why, and a worker that dies stops the
chair through the runtime's camera path."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import numpy as np
import pytest
from navigation_scripted import (
    CALIBRATION,
    PERIOD_NS,
    PLUGIN_MODULES,
    build,
    load,
    run,
    write_config,
)
from navigation_scripted import manager as scripted_manager

from robotstack.clock import ManualClock
from robotstack.estimate import Status
from robotstack.localizer_contract import LocalizerKind
from robotstack.runtime import assembly
from robotstack.runtime.localization_loop import CameraState
from robotstack.runtime.navigator import NavState
from robotstack.runtime.robot_config import RobotConfig, load_robot_config
from robotstack.runtime.worker import LocalizationWorkerError, ProcessLocalizer
from robotstack.stereo import StereoFrame


def _frame(left: int, right: int, sequence: int) -> StereoFrame:
    shape = (CALIBRATION.height, CALIBRATION.width)
    return StereoFrame(
        1_000 + sequence,
        np.full(shape, left, np.uint8),
        np.full(shape, right, np.uint8),
        CALIBRATION,
        sequence,
        original_stamp_ns=7,
    )


def _with_localizer(
    directory: Path, plugin: str, name: str, maps: tuple[str, ...] = ("map1",)
) -> RobotConfig:
    path = write_config(directory, maps=maps)
    path.write_text(path.read_text() + f'[[localizer]]\nplugin = "{plugin}"\nname = "{name}"\n')
    return load_robot_config(path, environ={})


def test_frames_cross_intact_and_estimates_come_back_by_name(tmp_path: Path) -> None:
    cfg = _with_localizer(tmp_path, "image-echo", "echo", maps=())
    localizer = ProcessLocalizer(cfg, plugin_modules=PLUGIN_MODULES)
    try:
        for sequence, (left, right) in enumerate([(10, 200), (90, 30), (255, 0)]):
            estimates = localizer.localize(5_000 + sequence, _frame(left, right, sequence))
            assert set(estimates) == {"echo"}  # wheel odometry has no frame input
            echo = estimates["echo"]
            assert echo.status is Status.OK and echo.stamp_ns == 5_000 + sequence
            assert echo.pose is not None and (echo.pose.x, echo.pose.y) == (left, right)
            assert echo.quality == 0.5 and echo.source == "echo"
        assert localizer.frames == 3
    finally:
        localizer.close()


def test_a_worker_that_cannot_build_its_pipeline_says_why(tmp_path: Path) -> None:
    cfg = _with_localizer(tmp_path, "no-such-plugin", "x")
    with pytest.raises(LocalizationWorkerError, match=r"refused to start.*no-such-plugin"):
        ProcessLocalizer(cfg, plugin_modules=PLUGIN_MODULES)


def test_a_dead_worker_stops_the_chair(tmp_path: Path) -> None:
    clock = ManualClock(1_000_000_000)
    cfg = load(tmp_path)
    runtime, _ = build(cfg, clock)
    runtime.localization.localizer = ProcessLocalizer(
        cfg, plugin_modules=PLUGIN_MODULES, reply_timeout_s=10
    )
    try:
        run(runtime, clock, 50)
        assert runtime.localization.camera.state is CameraState.RUNNING
        # ten frames read: nine handed over, the tenth in flight (its front end overlaps)
        assert runtime.navigator.stats.frames == 9
        assert runtime.localization.localizer.in_flight == 1  # type: ignore[attr-defined]
        pid = runtime.localization.localizer.pid  # type: ignore[attr-defined]
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        runtime.localization.localizer._process.join(10.0)  # type: ignore[attr-defined]
        # the frame in flight may have been localized before the kill: it is handed over
        late = runtime.localization.step()
        assert late is None or late.stamp_ns < clock.now_ns()
        if runtime.localization.camera.state is not CameraState.FAILED:
            clock.advance(PERIOD_NS)
            runtime.control.step(clock.now_ns())  # takes it: the next frame is not skipped
            assert runtime.localization.step() is None
        assert runtime.localization.camera.state is CameraState.FAILED
        clock.advance(PERIOD_NS)
        command = runtime.control.step(clock.now_ns())
        assert command.v_m_s == 0.0 and "localization worker ended" in command.reason
        assert runtime.stop_reason is not None
    finally:
        runtime.close()


def test_the_maps_run_only_in_the_worker(tmp_path: Path) -> None:
    clock = ManualClock(1_000_000_000)
    cfg = load(tmp_path)
    runtime, _ = build(cfg, clock)
    manager = scripted_manager()
    kinds = assembly.localizer_kinds(cfg, manager)
    maps = [name for name, kind in kinds.items() if kind is LocalizerKind.MAP]
    assert maps == ["map1", "map2"]
    pipeline = assembly.build_pipeline(cfg, clock, manager, kinds={LocalizerKind.INTEROCEPTIVE})
    assert list(pipeline.localizers) == ["wheel-odometry"]
    runtime.navigator = runtime.control.navigator = assembly.build_navigator(
        cfg,
        pipeline=pipeline,
        selector=assembly.build_selector(cfg, pipeline, map_names=maps),
        follower=assembly.build_follower(cfg, assembly.load_reference_line(cfg)),
        limits=runtime.drive.limits,
        map_names=maps,
    )
    runtime.localization.select = runtime.navigator.select
    runtime.localization.localizer = ProcessLocalizer(
        cfg, plugin_modules=PLUGIN_MODULES, names=maps
    )
    try:
        commands = run(runtime, clock, 40)
        assert commands[-1].state is NavState.FOLLOWING, commands[-1].reason
        step = runtime.navigator.last_step
        assert step is not None and set(step.estimates) == {"map1", "map2"}
    finally:
        runtime.close()
