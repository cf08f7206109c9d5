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

from robotstack.clock import ManualClock
from robotstack.drivers.zed2.frames import StereoFrame
from robotstack.estimate import Status
from robotstack.runtime.navigation import CameraState
from robotstack.runtime.robot_config import RobotConfig, load_robot_config
from robotstack.runtime.worker import LocalizationWorkerError, ProcessLocalizer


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
    runtime.localizer = ProcessLocalizer(cfg, plugin_modules=PLUGIN_MODULES, reply_timeout_s=10)
    try:
        run(runtime, clock, 50)
        assert runtime.camera_state is CameraState.RUNNING
        assert runtime.navigator.stats.frames == 10
        pid = runtime.localizer.pid  # type: ignore[attr-defined]
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        assert runtime.camera_step() is None
        assert runtime.camera_state is CameraState.FAILED
        clock.advance(PERIOD_NS)
        command = runtime.control_step(clock.now_ns())
        assert command.v_mps == 0.0 and "localization worker ended" in command.reason
        assert runtime.stop_reason is not None
    finally:
        runtime.close()
