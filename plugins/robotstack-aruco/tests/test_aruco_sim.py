"""ArUco markers in the simulator: the plugin's poses enter the map selector beside a visual map.

ArUco markers hang as textured planes in the office (``robotstack.sim.markers``) at the end of
the quick route's first straight. Frames rendered along that straight go through one
localization pipeline with a visual sparse map (built from rendered frames of the first 2 m only,
at true poses) and the ``aruco`` plugin loaded through its entry point; wheel odometry is the
true motion with a 1 % scale error. Then the selector runs over both maps. The aruco estimates
must be OK, within 0.1 m of the truth, and in the selector's valid set; beyond the visual map's
end the aruco localizer keeps the selection going.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from robotstack.clock import ManualClock
from robotstack.estimate import ODOM_FRAME, PoseEstimate, Status
from robotstack.geometry import Pose2D
from robotstack.localizer_contract import STEREO_FRAME, LocalizerContext, LocalizerSpec
from robotstack.localizers.visual.frontend import FrontEnd
from robotstack.localizers.visual.mapfile import save_map
from robotstack.localizers.visual.posed_map import map_from_posed_frames
from robotstack.plugins import PluginManager
from robotstack.runtime.pipeline import LocalizationPipeline
from robotstack.selection.params import SelectorParams
from robotstack.selection.selector import MapSelector
from robotstack.sim.markers import MarkerPlacement, marker_map_text, with_markers
from robotstack.sim.renderer import StereoRenderer
from robotstack.sim.world import World, load_world

pytestmark = pytest.mark.slow  # bakes the office with markers and localizes ~30 frames: ~15 s CPU
ROUTE = "quick"
CONDITION = 1
STEP_NS = 200_000_000  # 5 Hz
STEP_M = 0.2  # 1 m/s along the route
RUN_M = 4.0
MAP_M = 2.0
#: Three 0.4 m markers on a board across the aisle, 5 m ahead of the route's start, facing it.
MARKERS = [
    MarkerPlacement(3, 0.4, 9.0, 1.9, 0.9, math.pi),
    MarkerPlacement(7, 0.4, 9.0, 3.1, 0.9, math.pi),
    MarkerPlacement(11, 0.4, 9.0, 2.5, 1.5, math.pi),
]


@pytest.fixture(scope="module")
def world() -> World:
    return with_markers(load_world("office"), MARKERS)


@pytest.fixture(scope="module")
def renderer(world: World) -> StereoRenderer:
    return StereoRenderer(world, resolution="VGA")


@pytest.fixture(scope="module")
def files(world: World, renderer: StereoRenderer, tmp_path_factory: pytest.TempPathFactory):
    """The visual map of the first ``MAP_M`` metres and the marker map file."""
    route = world.route(ROUTE)
    front_end = FrontEnd()
    features, poses = [], []
    for k, s in enumerate(np.arange(0.0, MAP_M + 0.01, 0.4)):
        pose = route.pose_at(float(s))
        frame = renderer.render(pose, world.condition(CONDITION), stamp_ns=k, sequence=k)
        features.append(front_end.extract(frame))
        poses.append(renderer.camera_pose(pose))
    directory = tmp_path_factory.mktemp("aruco-sim")
    save_map(
        map_from_posed_frames(features, poses, T_base_cam=renderer.T_base_cam, condition="1"),
        directory / "visual.map",
    )
    (directory / "markers.toml").write_text(marker_map_text(MARKERS))
    return directory / "visual.map", directory / "markers.toml"


def test_marker_planes_are_added_without_changing_the_world() -> None:
    office = load_world("office")
    marked = with_markers(office, MARKERS)
    assert len(marked.surfaces) == len(office.surfaces) + len(MARKERS)
    assert all(s.name.startswith("marker_") for s in marked.surfaces[-len(MARKERS) :])
    assert "aruco:DICT_4X4_50:7" in marked.images and not office.images


def test_aruco_poses_enter_the_selector_beside_the_visual_map(
    world: World, renderer: StereoRenderer, files: tuple[Path, Path]
) -> None:
    visual_map, marker_map = files
    clock = ManualClock(0)
    manager = PluginManager(environ={"ROBOTSTACK_LOAD_PLUGINS": "aruco"})
    context = LocalizerContext(clock=clock, resources={"camera_mount": renderer.T_base_cam})
    specs = [
        LocalizerSpec(
            name="visual",
            plugin="visual-sparse-map",
            options={"map": str(visual_map), "frame": "map"},
            source="test",
        ),
        LocalizerSpec(
            name="aruco",
            plugin="aruco",
            options={"markers": str(marker_map), "frame": "map"},
            source="test",
        ),
    ]
    pipeline = LocalizationPipeline(manager=manager, specs=specs, context=context)
    selector = MapSelector(["visual", "aruco"], SelectorParams(window=3, max_age_s=0.25))
    route = world.route(ROUTE)
    start = route.pose_at(0.0)
    aruco_errors, visual_ok, results = [], [], []
    for k, s in enumerate(np.arange(STEP_M, RUN_M + 0.01, STEP_M)):
        stamp = (k + 1) * STEP_NS
        clock.set(stamp)
        truth = route.pose_at(float(s))
        frame = renderer.render(truth, world.condition(CONDITION), stamp_ns=stamp, sequence=k)
        estimates = pipeline.process(stamp, {STEREO_FRAME: frame})
        aruco = estimates["aruco"]
        if aruco.ok and aruco.pose is not None:
            aruco_errors.append((aruco.pose.distance_to(truth), abs(aruco.pose.yaw - truth.yaw)))
        visual_ok.append((float(s), estimates["visual"].ok))
        motion = start.inverse() @ truth
        odometry = Pose2D(1.01 * motion.x, 1.01 * motion.y, motion.yaw)
        odom = PoseEstimate(stamp, "wheel-odometry", ODOM_FRAME, Status.OK, odometry)
        result = selector.step(stamp, estimates, odom)
        results.append((float(s), truth, result))

    steps = len(results)
    assert len(aruco_errors) >= steps - 2, f"aruco OK in {len(aruco_errors)}/{steps} frames"
    worst_m = max(e for e, _ in aruco_errors)
    worst_yaw = max(y for _, y in aruco_errors)
    print(f"aruco: {len(aruco_errors)}/{steps} OK, worst {worst_m:.3f} m, {worst_yaw:.3f} rad")
    assert worst_m < 0.1 and worst_yaw < 0.05
    assert sum(ok for s, ok in visual_ok if s <= MAP_M) >= 8  # the visual map works on its part

    selected = [(s, truth, r) for s, truth, r in results if r.ok]
    assert len(selected) >= steps - 5, [r.status.value for _, _, r in results]
    assert all(r.pose is not None and r.pose.distance_to(t) < 0.1 for _, t, r in selected)
    in_valid = [s for s, _, r in selected if "aruco" in r.trace.valid]
    assert len(in_valid) >= len(selected) - 2  # aruco agrees with the odometry: it stays valid
    both = [s for s, _, r in selected if set(r.trace.valid) == {"visual", "aruco"}]
    assert both, "aruco and the visual map never valid together"
    assert any(r.selected == "aruco" for _, _, r in selected), "aruco never selected"
