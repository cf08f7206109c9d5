"""The builders: the closed-loop sim camera sits where the robot file mounts it and renders at
the simulated chair's pose; the simulator peer starts at the route's start; a start index off
the line is a configuration error naming the key."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from navigation_scripted import write_config

from robotstack.clock import ManualClock
from robotstack.errors import ConfigError
from robotstack.geometry import Pose2D
from robotstack.runtime import assembly
from robotstack.runtime.chair_camera import ChairCamera
from robotstack.runtime.robot_config import RobotConfig, load_robot_config

MOUNT = "[camera.mount]\nx_m = 0.35\ny_m = 0.06\nz_m = 1.05\n"


def _config(directory: Path, *, mount: bool = False, start_index: int = 0) -> RobotConfig:
    path = write_config(directory)
    text = path.read_text()
    if mount:
        text = text.replace('source = "sim:office"\n', 'source = "sim:office"\n' + MOUNT)
    text = text.replace('file = "route.csv"', f'file = "route.csv"\nstart_index = {start_index}')
    path.write_text(text)
    return load_robot_config(path, environ={})


def test_sim_camera_renders_at_the_chair_from_the_configured_mount(tmp_path: Path) -> None:
    cfg = _config(tmp_path, mount=True, start_index=4)
    clock = ManualClock(10**9)
    line = assembly.load_reference_line(cfg)
    start = assembly.start_pose(cfg, line)
    assert start == Pose2D(2.0, 0.0, 0.0)  # keyframe 4 of a line along +x every 0.5 m
    drive = assembly.build_drive(cfg, clock, sim_start=Pose2D(4.0, 2.5, 0.0))
    try:
        assert drive.simulator is not None
        assert drive.simulator.ground_truth == Pose2D(4.0, 2.5, 0.0)
        camera = assembly.open_camera(cfg, clock, drive)
        assert isinstance(camera, ChairCamera) and cfg.camera.mount is not None
        np.testing.assert_allclose(camera.renderer.T_base_cam, cfg.camera.mount.T_base_cam())
        frame = camera.read()
        assert frame is not None and frame.stamp_ns == clock.now_ns()
        camera.close()
        assert camera.read() is None
    finally:
        drive.close()


def test_a_start_index_off_the_line_names_the_key(tmp_path: Path) -> None:
    cfg = _config(tmp_path, start_index=41)
    line = assembly.load_reference_line(cfg)
    with pytest.raises(ConfigError, match=r"route\.start_index.*0\.\.40"):
        assembly.build_follower(cfg, line)
