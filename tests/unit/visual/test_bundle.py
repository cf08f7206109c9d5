"""Bundle adjustment: it reduces pose and point error on perturbed synthetic problems."""

from __future__ import annotations

import numpy as np
import pytest

from robotstack.drivers.zed2.frames import StereoCalibration
from robotstack.errors import InputError
from robotstack.localizers.visual.bundle import (
    Observations,
    bundle_adjust,
    inlier_mask,
    project,
)
from robotstack.localizers.visual.geometry3d import (
    invert_pose,
    params_to_pose,
)

CALIB = StereoCalibration(672, 376, 350.0, 350.0, 336.0, 188.0, 0.12)
SCALE = 1.2


def _scene(rng: np.random.Generator, n_cam: int = 6, n_pt: int = 300) -> tuple:
    """Cameras moving along +z (optical), points in front of them, all observed where visible."""
    T_map_cam = np.tile(np.eye(4), (n_cam, 1, 1))
    T_map_cam[:, 2, 3] = np.arange(n_cam) * 0.5
    T_map_cam[:, 0, 3] = 0.1 * np.sin(np.arange(n_cam))
    T_cam_map = np.array([invert_pose(T) for T in T_map_cam])
    points = np.column_stack(
        [rng.uniform(-4, 4, n_pt), rng.uniform(-2, 2, n_pt), rng.uniform(3, 8, n_pt)]
    )
    cams, pts = np.meshgrid(np.arange(n_cam), np.arange(n_pt), indexing="ij")
    cams, pts = cams.ravel(), pts.ravel()
    uv, right, depth = project(T_cam_map[cams, :3, :3], T_cam_map[cams, :3, 3], points[pts], CALIB)
    inside = (
        (uv[:, 0] >= 0) & (uv[:, 0] < CALIB.width) & (uv[:, 1] >= 0) & (uv[:, 1] < CALIB.height)
    )
    inside &= depth > 0.1
    octave = rng.integers(0, 3, len(cams))
    noise = rng.normal(0.0, 0.3, (len(cams), 3)) * (SCALE**octave)[:, None]
    right = np.where(rng.random(len(cams)) < 0.8, right + noise[:, 2], np.nan)
    obs = Observations(
        camera=cams[inside],
        point=pts[inside],
        uv_px=(uv + noise[:, :2])[inside],
        right_x_px=right[inside],
        octave=octave[inside],
    )
    return T_cam_map, points, obs


def _perturb(rng: np.random.Generator, T_cam_map: np.ndarray, points: np.ndarray) -> tuple:
    noisy_T = T_cam_map.copy()
    for k in range(1, len(T_cam_map)):
        delta = np.concatenate([rng.normal(0, 0.01, 3), rng.normal(0, 0.05, 3)])
        noisy_T[k] = params_to_pose(delta) @ T_cam_map[k]
    noisy_pts = points + rng.normal(0, 0.2, points.shape)
    return noisy_T, noisy_pts


def _pose_error(a: np.ndarray, b: np.ndarray) -> float:
    return float(
        np.mean(
            [
                np.linalg.norm(invert_pose(x)[:3, 3] - invert_pose(y)[:3, 3])
                for x, y in zip(a, b, strict=True)
            ]
        )
    )


def test_bundle_adjust_reduces_pose_and_point_error() -> None:
    rng = np.random.default_rng(3)
    T_true, pts_true, obs = _scene(rng)
    T0, pts0 = _perturb(rng, T_true, pts_true)
    fixed = np.zeros(len(T0), dtype=bool)
    fixed[0] = True
    result = bundle_adjust(
        T0,
        pts0,
        obs,
        calibration=CALIB,
        scale_factor=SCALE,
        fixed_cameras=fixed,
        max_evaluations=100,
    )
    assert result.final_cost < 0.2 * result.initial_cost
    assert _pose_error(result.T_cam_map, T_true) < 0.3 * _pose_error(T0, T_true)
    point_err_before = np.median(np.linalg.norm(pts0 - pts_true, axis=1))
    point_err_after = np.median(np.linalg.norm(result.points - pts_true, axis=1))
    assert point_err_after < 0.5 * point_err_before
    np.testing.assert_allclose(result.T_cam_map[0], T0[0])  # the fixed camera did not move
    assert inlier_mask(result.T_cam_map, result.points, obs, CALIB, SCALE).mean() > 0.9


def test_bundle_adjust_is_robust_to_gross_outliers() -> None:
    rng = np.random.default_rng(5)
    T_true, pts_true, obs = _scene(rng)
    bad = rng.random(len(obs)) < 0.05
    uv = obs.uv_px.copy()
    uv[bad] += rng.uniform(30, 80, (int(bad.sum()), 2))
    obs = Observations(obs.camera, obs.point, uv, obs.right_x_px, obs.octave)
    T0, pts0 = _perturb(rng, T_true, pts_true)
    fixed = np.zeros(len(T0), dtype=bool)
    fixed[0] = True
    result = bundle_adjust(
        T0,
        pts0,
        obs,
        calibration=CALIB,
        scale_factor=SCALE,
        fixed_cameras=fixed,
        max_evaluations=100,
    )
    assert _pose_error(result.T_cam_map, T_true) < 0.03
    inliers = inlier_mask(result.T_cam_map, result.points, obs, CALIB, SCALE)
    assert np.mean(~inliers[bad]) > 0.9  # the outliers are found as such


def test_bundle_adjust_refuses_a_free_gauge() -> None:
    rng = np.random.default_rng(1)
    T_true, pts_true, obs = _scene(rng, n_cam=2, n_pt=20)
    with pytest.raises(InputError, match="gauge"):
        bundle_adjust(
            T_true,
            pts_true,
            obs,
            calibration=CALIB,
            scale_factor=SCALE,
            fixed_cameras=np.zeros(2, dtype=bool),
        )
