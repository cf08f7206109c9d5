"""What a recording says about its run (robotstack.runtime.run_description): each map file with
its SHA-256, the robot config attached, and the scene drawn from the maps (keyframes, points
decimated, the camera mount from the map when the config has none)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from posed_scene import corridor_map

from robotstack.localizers.visual.mapfile import save_map
from robotstack.runtime import run_description
from robotstack.runtime.robot_config import load_robot_config


def test_run_info_and_scene_from_the_config(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    visual_map, _, _ = corridor_map(end_m=6.0)
    save_map(visual_map, tmp_path / "m1.map")
    config = tmp_path / "robot.toml"
    config.write_text(
        '[robot]\nname = "chair"\n[can]\ninterface = "virtual"\nchannel = "t"\n'
        'simulator = true\n[camera]\nsource = "sim:office"\n'
        '[[localizer]]\nplugin = "visual-sparse-map"\nname = "m1"\nmap = "m1.map"\n'
        'frame = "office"\n[route]\nmap = "m1"\n'
    )
    cfg = load_robot_config(config, environ={})
    monkeypatch.setattr(run_description, "MAX_SCENE_POINTS", 50)
    info, scene = run_description.describe(cfg, np.array([[0.0, 0.0], [1.0, 0.0]]), 7)
    digest = hashlib.sha256((tmp_path / "m1.map").read_bytes()).hexdigest()
    assert info.metadata["maps"] == {"m1": str(tmp_path / "m1.map"), "m1.sha256": digest}
    assert info.metadata["robotstack"]["robot"] == "chair"
    assert info.attachments["robot.toml"] == ("application/toml", config.read_bytes())
    resolved = json.loads(info.attachments["robot-config.json"][1])
    assert resolved["name"] == "chair" and resolved["localizers"][0]["name"] == "m1"
    assert scene.log_ns == info.log_ns == 7 and scene.map_frame == "office"
    np.testing.assert_allclose(scene.T_base_cam, visual_map.T_base_cam)  # no [camera.mount]
    m1 = scene.maps["m1"]
    assert m1.keyframes.shape == (len(visual_map.kf_stamps_ns), 4, 4)
    assert len(visual_map.pt_xyz) > 50 >= len(m1.points) >= 25
    np.testing.assert_allclose(m1.points[0], visual_map.pt_xyz[0])
