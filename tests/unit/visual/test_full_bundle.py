"""Whole-map bundle adjustment: a drifted chain of keyframes and noisy points, observed with
pixel noise, is pulled back towards the truth; the first camera carries the map frame."""

from __future__ import annotations

import numpy as np
import pytest
from test_bundle import CALIB, SCALE, observe_all

from robotstack.errors import InputError
from robotstack.localizers.visual.bundle import (
    Observations,
    full_bundle_adjust,
    inlier_mask,
    squared_errors,
)
from robotstack.localizers.visual.geometry3d import invert_pose, params_to_pose


def _strip(rng: np.random.Generator, n_cam: int) -> tuple[np.ndarray, np.ndarray, Observations]:
    """Cameras sliding sideways (optical x) past a wall of points 4-8 m ahead."""
    T_map_cam = np.tile(np.eye(4), (n_cam, 1, 1))
    T_map_cam[:, 0, 3] = np.arange(n_cam) * 0.6
    T_cam_map = np.array([invert_pose(T) for T in T_map_cam])
    n_pt = 60 * n_cam
    points = np.column_stack(
        [
            rng.uniform(-3.0, 0.6 * n_cam + 3.0, n_pt),
            rng.uniform(-2.0, 2.0, n_pt),
            rng.uniform(4.0, 8.0, n_pt),
        ]
    )
    obs = observe_all(rng, T_cam_map, points, pixel_noise=0.5, stereo_fraction=0.7)
    return T_cam_map, points, obs


def _centres(T_cam_map: np.ndarray) -> np.ndarray:
    return np.array([invert_pose(T)[:3, 3] for T in T_cam_map])


def test_full_bundle_adjust_reduces_drift_and_point_error() -> None:
    rng = np.random.default_rng(8)
    n_cam = 40
    T_true, pts_true, obs = _strip(rng, n_cam)
    assert len(obs) > 20_000
    # drift: each camera's error adds to the previous one's (a random walk along the chain)
    drift = np.cumsum(
        np.column_stack([rng.normal(0, 0.003, (n_cam, 3)), rng.normal(0, 0.02, (n_cam, 3))]),
        axis=0,
    )
    drift[0] = 0.0
    T0 = np.array([params_to_pose(d) @ T for d, T in zip(drift, T_true, strict=True)])
    pts0 = pts_true + rng.normal(0.0, 0.1, pts_true.shape)
    result = full_bundle_adjust(T0, pts0, obs, calibration=CALIB, scale_factor=SCALE)
    before = np.linalg.norm(_centres(T0) - _centres(T_true), axis=1)
    after = np.linalg.norm(_centres(result.T_cam_map) - _centres(T_true), axis=1)
    assert before.max() > 0.15
    assert after.max() < 0.2 * before.max()
    assert np.sqrt(np.mean(after**2)) < 0.02
    point_before = np.median(np.linalg.norm(pts0 - pts_true, axis=1))
    point_after = np.median(np.linalg.norm(result.points - pts_true, axis=1))
    assert point_after < 0.3 * point_before
    np.testing.assert_array_equal(result.T_cam_map[0], T0[0])  # camera 0 carries the map frame
    # at the noise floor: no more than the (robust) cost of the true poses and points
    at_truth = squared_errors(T_true, pts_true, obs, CALIB, SCALE)
    assert result.final_cost <= float(np.sum(at_truth))
    assert inlier_mask(result.T_cam_map, result.points, obs, CALIB, SCALE).mean() > 0.9


def test_full_bundle_adjust_needs_two_cameras() -> None:
    rng = np.random.default_rng(1)
    T_true, pts_true, obs = _strip(rng, 2)
    keep = obs.camera == 0
    single = Observations(
        obs.camera[keep], obs.point[keep], obs.uv_px[keep], obs.right_x_px[keep], obs.octave[keep]
    )
    with pytest.raises(InputError, match="two cameras"):
        full_bundle_adjust(T_true[:1], pts_true, single, calibration=CALIB, scale_factor=SCALE)
