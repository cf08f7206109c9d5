"""Simulator: vision-only mapping of the demo's quick-route mapping drive at night (condition 3:
blinds open, dark windows, desk lamps): its stations 0.3 m apart through the first corner, its
renderer seed, the demo's mapper settings, but no wheel odometry.

At the corner (11.5° of turn per frame) the constant-velocity prediction misses the turn; its
guided search once found 99 matches at a pose 0.57 m off sideways (for far points a sideways
shift looks like a turn), and the map drifted from there (keyframe ATE 0.32 m). The tracker now
lets the wide-baseline fallback compete when the motion model keeps fewer than half of the last
frame's inliers (docs/visual-mapping.md, Tracking, step 5)."""

from __future__ import annotations

import numpy as np
import pytest

from robotstack.evaluation import accuracy
from robotstack.localizers.visual.frontend import FrontEnd
from robotstack.localizers.visual.mapping import build_map
from robotstack.runtime.demo.maps import SLAM_CONFIG, map_stations_m, mount_of
from robotstack.runtime.demo.settings import quick
from robotstack.sim.renderer import StereoRenderer
from robotstack.sim.world import load_world

pytestmark = pytest.mark.slow  # renders and maps 30 VGA frames
FRAMES = 30  # 9 m: up the aisle, the corner, the first metres west


def test_night_corner_maps_without_odometry() -> None:
    settings = quick()
    world = load_world(settings.world)
    route = settings.route(world)
    mount = mount_of(settings)
    renderer = StereoRenderer(
        world, resolution=settings.resolution, mount=mount, seed=settings.map_seed + 3
    )
    front_end = FrontEnd()
    stations = map_stations_m(route.length_m, settings.map_spacing_m, route.closed)[:FRAMES]
    features, truth = [], []
    for index, s_m in enumerate(stations):
        pose = route.pose_at(float(s_m))
        frame = renderer.render(pose, world.condition(3), stamp_ns=index * 10**8, sequence=index)
        features.append(front_end.extract(frame))
        truth.append(renderer.camera_pose(pose))
    visual_map = build_map(
        features,
        calibration=renderer.calibration,
        T_base_cam=mount,
        condition="3",
        config=SLAM_CONFIG,
    )
    stamps = [f.stamp_ns for f in features]
    kf_truth = np.array(truth)[[stamps.index(int(s)) for s in visual_map.kf_stamps_ns]]
    ate = accuracy(kf_truth, visual_map.kf_T_map_cam, "se3").position_3d_m
    print(f"\nnight corner: {visual_map.n_keyframes} keyframes, ATE {ate.rmse:.3f} m")
    assert ate.rmse < 0.05  # measured 0.018 m (0.197 m before the fallback competed)
