"""Test helper: a small visual map of the simulated office, built at the renderer's true poses."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from robotstack.drivers.joyunit.virtual import unique_channel
from robotstack.localizers.visual.frontend import FrontEnd
from robotstack.localizers.visual.mapfile import save_map
from robotstack.localizers.visual.posed_map import map_from_posed_frames
from robotstack.sim.renderer import StereoRenderer
from robotstack.sim.world import load_world


def posed_route_map(
    path: Path, *, route_name: str, length_m: float, spacing_m: float = 0.4
) -> Path:
    """Write to ``path`` a condition-1 VGA map of the first ``length_m`` of ``route_name``, one
    keyframe every ``spacing_m``, and return ``path``."""
    world = load_world("office")
    route = world.route(route_name)
    renderer = StereoRenderer(world, resolution="VGA")
    front_end = FrontEnd()
    features, poses = [], []
    for k, s in enumerate(np.arange(0.0, length_m + 0.01, spacing_m)):
        pose = route.pose_at(float(s))
        frame = renderer.render(pose, world.condition(1), stamp_ns=k * 10**8, sequence=k)
        features.append(front_end.extract(frame))
        poses.append(renderer.camera_pose(pose))
    visual_map = map_from_posed_frames(
        features, poses, T_base_cam=renderer.T_base_cam, condition="1"
    )
    save_map(visual_map, path)
    return path


def write_sim_config(
    directory: Path, *, route: str, name: str, max_pose_age_s: float = 0.3
) -> Path:
    """A robot TOML in ``directory`` for the simulator on virtual CAN with ``map1.map`` of
    ``directory``, wheel odometry and a short selector window; returns its path."""
    path = directory / f"robot-{unique_channel('cfg')}.toml"
    path.write_text(
        f"""[robot]
name = "{name}"
[can]
interface = "virtual"
channel = "{unique_channel(name)}"
simulator = true
[camera]
source = "sim:office?condition=1&route={route}&fps=5"
[[localizer]]
plugin = "wheel-odometry"
name = "wheel-odometry"
[[localizer]]
plugin = "visual-sparse-map"
name = "map1"
frame = "map"
map = "map1.map"
[selector]
window = 3
[route]
map = "map1"
[follower]
max_speed_m_s = 0.3
lookahead_m = 0.8
goal_tolerance_m = 0.3
[control]
rate_hz = 50.0
max_pose_age_s = {max_pose_age_s}
"""
    )
    return path
