"""Rendering geometry: projection, disparity, depth and occlusion are exact for planes."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from robotstack.geometry import Pose2D
from robotstack.sim.appearance import appearance_of
from robotstack.sim.camera import camera_mount
from robotstack.sim.renderer import StereoRenderer
from robotstack.sim.world import World

Room = Callable[..., World]

#: A 10 cm dark square facing -x, centred on (6.0, 5.3, 1.2): 4 m ahead of a camera at x = 2.
MARKER = {
    "name": "marker",
    "from": [6.0, 5.35],
    "to": [6.0, 5.25],
    "z_m": [1.15, 1.25],
    "texture": "paint_dark",
}
CENTRE = np.array([6.0, 5.3, 1.2, 1.0])
POSE = Pose2D(2.0, 5.0, 0.0)


def _centroid(image: np.ndarray) -> tuple[float, float]:
    rows, cols = np.nonzero(image < 100)
    assert len(rows) > 20, "marker not visible"
    return float(cols.mean()), float(rows.mean())


@pytest.mark.parametrize("resolution", ["VGA", "HD720"])
def test_known_point_lands_on_predicted_pixel_in_both_eyes(
    resolution: str, plain_room: Room
) -> None:
    world = plain_room([MARKER])
    renderer = StereoRenderer(world, resolution=resolution)
    cal = renderer.calibration
    view = renderer.render_view(POSE, world.condition(1))
    T_left = renderer.camera_pose(POSE)
    T_right = renderer.right_eye_pose(T_left)
    predicted, rasters = [], []
    for T in (T_left, T_right):
        x, y, z, _ = np.linalg.inv(T) @ CENTRE
        predicted.append((cal.fx * x / z + cal.cx, cal.fy * y / z + cal.cy, z))
        # The marker is fronto-parallel: its image is an axis-aligned square of half-size h px;
        # a hard-edged raster covers the pixels whose centres fall inside it.
        h = cal.fx * 0.05 / z
        cols = np.arange(cal.width)[np.abs(np.arange(cal.width) - predicted[-1][0]) <= h]
        rows = np.arange(cal.height)[np.abs(np.arange(cal.height) - predicted[-1][1]) <= h]
        rasters.append((cols.mean(), rows.mean()))
    left_px = _centroid(view.clean_left.image)
    right_px = _centroid(view.clean_right.image)
    # Against the raster of the exact projection: sub-pixel agreement.
    assert left_px == pytest.approx(rasters[0], abs=0.15)
    assert right_px == pytest.approx(rasters[1], abs=0.15)
    # Against the continuous projection: within the half pixel a hard edge can move.
    assert left_px == pytest.approx(predicted[0][:2], abs=0.5)
    assert right_px == pytest.approx(predicted[1][:2], abs=0.5)
    depth = predicted[0][2]
    assert depth == pytest.approx(4.0)
    disparity = left_px[0] - right_px[0]
    assert disparity == pytest.approx(cal.fx * cal.baseline_m / depth, abs=0.5)
    assert left_px[1] == pytest.approx(right_px[1], abs=0.05)  # rectified: rows correspond
    u, v = round(left_px[0]), round(left_px[1])
    assert view.clean_left.depth_m()[v, u] == pytest.approx(4.0, rel=1e-5)


def test_floor_depth_matches_the_pinhole_model(plain_room: Room) -> None:
    world = plain_room()
    renderer = StereoRenderer(world, mount=camera_mount(height_m=1.0))
    cal = renderer.calibration
    eye = renderer.render_eye(appearance_of(world, world.condition(1)), renderer.camera_pose(POSE))
    depth = eye.depth_m()
    column = round(cal.cx)
    for row in (260, 300, 340, 375):
        expected = 1.0 * cal.fy / (row - cal.cy)
        assert depth[row, column] == pytest.approx(expected, rel=1e-4)


def test_camera_pitch_moves_the_horizon_down(plain_room: Room) -> None:
    world = plain_room([MARKER])
    level = StereoRenderer(world)
    tilted = StereoRenderer(world, mount=camera_mount(pitch_down_rad=0.05))
    condition = world.condition(1)
    v_level = _centroid(level.render_view(POSE, condition).clean_left.image)[1]
    v_tilted = _centroid(tilted.render_view(POSE, condition).clean_left.image)[1]
    # Looking down by 0.05 rad moves a point ahead upwards in the image by about fy * 0.05 px.
    assert v_level - v_tilted == pytest.approx(350.0 * 0.05, rel=0.05)


def test_occlusion_keeps_the_nearest_surface_whatever_the_draw_order(plain_room: Room) -> None:
    # A dark panel 2 m in front of the camera, a light one behind it at 4 m: both in view.
    near = {
        "name": "near",
        "from": [4.0, 5.2],
        "to": [4.0, 4.8],
        "z_m": [0.8, 1.2],
        "texture": "paint_dark",
    }
    far = {
        "name": "far",
        "from": [6.0, 5.6],
        "to": [6.0, 4.4],
        "z_m": [0.6, 1.4],
        "texture": "paint_light",
    }
    front_first = plain_room([near, far])
    back_first = plain_room([far, near])
    images = []
    for world in (front_first, back_first):
        renderer = StereoRenderer(world)
        eye = renderer.render_eye(
            appearance_of(world, world.condition(1)), renderer.camera_pose(POSE)
        )
        images.append(eye)
    np.testing.assert_array_equal(images[0].image, images[1].image)
    np.testing.assert_array_equal(images[0].inverse_depth, images[1].inverse_depth)
    depth = images[0].depth_m()
    cal = StereoRenderer(front_first).calibration
    centre = (round(cal.cy), round(cal.cx))
    assert depth[centre] == pytest.approx(2.0, rel=1e-5)
    assert images[0].image[centre] == 30  # the near dark panel, not the far light one
    # Just outside the near panel's edge (0.2 m at 2 m -> 35 px) the far panel shows, at 4 m.
    beside = (centre[0], centre[1] + 45)
    assert depth[beside] == pytest.approx(4.0, rel=1e-5)
    assert images[0].image[beside] == 200


def test_no_holes_anywhere_along_the_route(office_renderer: StereoRenderer) -> None:
    world = office_renderer.world
    appearance = appearance_of(world, world.condition(1))
    for pose in world.route("loop").sample(4.0):
        eye = office_renderer.render_eye(appearance, office_renderer.camera_pose(Pose2D(*pose)))
        assert (eye.inverse_depth > 0).all()
