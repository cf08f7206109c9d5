"""The renderer's mip levels lie where the full-size texture does (no stretch with distance)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from robotstack.geometry import Pose2D
from robotstack.sim.appearance import appearance_of
from robotstack.sim.renderer import StereoRenderer
from robotstack.sim.world import Surface, World

Room = Callable[..., World]

PX_PER_M = 150.0
#: A 9 m x 2 m panel at x = 9.5 facing -x (texture columns towards world -y), top edge 2.2 m up.
WIDTH_M, HEIGHT_M = 9.0, 2.0
ORIGIN = np.array([9.5, 9.5, 2.2])
#: Gaussian blobs (texel column, texel row of the full-size texture, framed) far from the
#: texture's corner, where a mis-registered level is displaced most.
BLOBS = ((1200.0, 150.0), (1000.0, 190.0), (700.0, 120.0))
SIGMA_TEXELS = 25.0


def _panel_image() -> np.ndarray:
    """Framed albedo (H + 2, W + 2): grey 60 with bright Gaussian blobs at :data:`BLOBS`."""
    rows = np.arange(round(HEIGHT_M * PX_PER_M) + 2, dtype=np.float64)[:, None]
    cols = np.arange(round(WIDTH_M * PX_PER_M) + 2, dtype=np.float64)[None, :]
    image = np.full((len(rows), cols.shape[1]), 60.0)
    for x, y in BLOBS:
        image += 150.0 * np.exp(-((cols - x) ** 2 + (rows - y) ** 2) / (2 * SIGMA_TEXELS**2))
    return np.asarray(np.rint(image), np.uint8)


def _blob_world(plain_room: Room) -> World:
    panel = Surface(
        name="panel",
        origin=ORIGIN,
        u=np.array([0.0, -1.0, 0.0]),
        v=np.array([0.0, 0.0, -1.0]),
        width_m=WIDTH_M,
        height_m=HEIGHT_M,
        texture="blobs",
        slot=None,
        px_per_m=PX_PER_M,
    )
    return plain_room().with_surfaces([panel], images={"blobs": _panel_image()})


@pytest.mark.parametrize(("camera_x", "level"), [(1.0, 1), (-3.5, 2)])
def test_blobs_land_on_their_projection_at_every_mip_level(
    camera_x: float, level: int, plain_room: Room
) -> None:
    world = _blob_world(plain_room)
    renderer = StereoRenderer(world, resolution="VGA")
    cal = renderer.calibration
    pose = Pose2D(camera_x, 5.0, 0.0)
    T_cam = renderer.camera_pose(pose)
    depth = 9.5 - camera_x
    assert int(np.log2(PX_PER_M * depth / cal.fx)) == level  # the level this distance draws
    appearance = appearance_of(world, world.condition(1))
    assert len(appearance.surfaces[-1].levels) > level
    image = renderer.render_eye(appearance, T_cam).image.astype(np.float64)
    sx = (round(WIDTH_M * PX_PER_M)) / WIDTH_M
    world_to_cam = np.linalg.inv(T_cam)
    u_axis, v_axis = np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, -1.0])
    for x, y in BLOBS:
        # texel centre x of the framed full-size texture lies at surface coordinate (x - 0.5) / sx
        point = ORIGIN + (x - 0.5) / sx * u_axis + (y - 0.5) / sx * v_axis
        cx, cy, cz, _ = world_to_cam @ np.r_[point, 1.0]
        u, v = cal.fx * cx / cz + cal.cx, cal.fy * cy / cz + cal.cy
        radius = 4.0 * SIGMA_TEXELS / sx * cal.fx / cz
        cols, rows = np.meshgrid(np.arange(cal.width), np.arange(cal.height))
        near = np.hypot(cols - u, rows - v) <= radius
        weight = np.clip(image - 60.0, 0.0, None) * near
        centroid = (
            float((weight * cols).sum() / weight.sum()),
            float((weight * rows).sum() / weight.sum()),
        )
        assert centroid == pytest.approx((u, v), abs=0.03), f"blob at texel ({x}, {y})"
