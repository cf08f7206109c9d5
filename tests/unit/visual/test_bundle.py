"""Bundle adjustment: it reduces pose and point error on perturbed synthetic problems."""

from __future__ import annotations

import numpy as np
import pytest

from robotstack.errors import InputError
from robotstack.localizers.visual.bundle import (
    Observations,
    PoseFactors,
    bundle_adjust,
    inlier_mask,
    project,
)
from robotstack.localizers.visual.geometry3d import (
    invert_pose,
    params_to_pose,
    rotation_angle,
    yaw_pose,
)
from robotstack.localizers.visual.model import default_camera_mount
from robotstack.stereo import StereoCalibration

CALIB = StereoCalibration(672, 376, 350.0, 350.0, 336.0, 188.0, 0.12)
SCALE = 1.2


def observe_all(
    rng: np.random.Generator,
    T_cam_map: np.ndarray,
    points: np.ndarray,
    *,
    pixel_noise: float = 0.3,
    stereo_fraction: float = 0.8,
) -> Observations:
    """Every point in every camera where it projects into the image (0.1 m or more ahead), with
    pixel noise scaled by a random octave; ``stereo_fraction`` of them with a right-image x."""
    cams, pts = np.meshgrid(np.arange(len(T_cam_map)), np.arange(len(points)), indexing="ij")
    cams, pts = cams.ravel(), pts.ravel()
    uv, right, depth = project(T_cam_map[cams, :3, :3], T_cam_map[cams, :3, 3], points[pts], CALIB)
    inside = (
        (uv[:, 0] >= 0) & (uv[:, 0] < CALIB.width) & (uv[:, 1] >= 0) & (uv[:, 1] < CALIB.height)
    )
    inside &= depth > 0.1
    octave = rng.integers(0, 3, len(cams))
    noise = rng.normal(0.0, pixel_noise, (len(cams), 3)) * (SCALE**octave)[:, None]
    right = np.where(rng.random(len(cams)) < stereo_fraction, right + noise[:, 2], np.nan)
    return Observations(
        camera=cams[inside],
        point=pts[inside],
        uv_px=(uv + noise[:, :2])[inside],
        right_x_px=right[inside],
        octave=octave[inside],
    )


def _scene(rng: np.random.Generator, n_cam: int = 6, n_pt: int = 300) -> tuple:
    """Cameras moving along +z (optical), points in front of them, all observed where visible."""
    T_map_cam = np.tile(np.eye(4), (n_cam, 1, 1))
    T_map_cam[:, 2, 3] = np.arange(n_cam) * 0.5
    T_map_cam[:, 0, 3] = 0.1 * np.sin(np.arange(n_cam))
    T_cam_map = np.array([invert_pose(T) for T in T_map_cam])
    points = np.column_stack(
        [rng.uniform(-4, 4, n_pt), rng.uniform(-2, 2, n_pt), rng.uniform(3, 8, n_pt)]
    )
    obs = observe_all(rng, T_cam_map, points)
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


def _base_pose(T_cam_map: np.ndarray, mount: np.ndarray) -> np.ndarray:
    return invert_pose(T_cam_map) @ invert_pose(mount)


def camera_without_observations() -> tuple:
    """Two cameras, no observation: camera 0 fixed, camera 1 started tilted and misplaced;
    floor and odometry factors (0.5 m ahead, turned 0.1 rad) say where it is. Returns
    ``(T_cam_map (2,4,4), empty observations, factors, true base_link pose of camera 1)``."""
    mount = default_camera_mount(1.0)
    first = yaw_pose(1.0, 2.0, 0.3) @ mount
    truth = yaw_pose(1.0, 2.0, 0.3) @ yaw_pose(0.5, 0.0, 0.1) @ mount
    start = params_to_pose(np.array([0.05, -0.03, 0.02, 0.1, 0.2, -0.1])) @ invert_pose(truth)
    factors = PoseFactors(
        T_base_cam=mount,
        floor_z_m=0.0,
        floor_sigma_m=0.005,
        odom_first=np.array([0]),
        odom_second=np.array([1]),
        odom_motion=np.array([[0.5, 0.0, 0.1]]),
        odom_sigma=np.array([[0.01, 0.01, 0.005]]),
    )
    no_obs = Observations(
        np.zeros(0, np.int64),
        np.zeros(0, np.int64),
        np.zeros((0, 2)),
        np.zeros(0),
        np.zeros(0, np.int64),
    )
    return np.array([invert_pose(first), start]), no_obs, factors, truth @ invert_pose(mount)


def assert_base_pose(T_cam_map: np.ndarray, factors: PoseFactors, want: np.ndarray) -> None:
    """The base_link pose of camera ``T_cam_map`` is ``want`` (2 mm, 1 mrad)."""
    got = _base_pose(T_cam_map, factors.T_base_cam)
    np.testing.assert_allclose(got[:3, 3], want[:3, 3], atol=2e-3)
    assert rotation_angle(got[:3, :3].T @ want[:3, :3]) < 1e-3


def test_floor_and_odometry_factors_place_a_camera_without_observations() -> None:
    """The free camera ends where the odometry factor says and level on the floor."""
    T_cam_map, no_obs, factors, want = camera_without_observations()
    result = bundle_adjust(
        T_cam_map,
        np.zeros((1, 3)),
        no_obs,
        calibration=CALIB,
        scale_factor=SCALE,
        fixed_cameras=np.array([True, False]),
        fixed_points=np.array([True]),
        factors=factors,
        max_evaluations=50,
        robust_rounds=1,
    )
    assert_base_pose(result.T_cam_map[1], factors, want)
    np.testing.assert_allclose(result.T_cam_map[0], T_cam_map[0])  # fixed stays


def test_odometry_factor_is_weighed_against_the_reprojections() -> None:
    """A wrong odometry factor with a loose sigma barely moves a well-observed camera; with a
    tight sigma it pulls the camera towards itself."""
    rng = np.random.default_rng(5)
    T_true, pts_true, obs = _scene(rng, n_cam=3, n_pt=200)
    mount = np.eye(4)  # base_link = camera: the motion is then in the optical frame's x-y
    base = [invert_pose(T) for T in T_true]
    honest = invert_pose(base[1]) @ base[2]
    wrong = np.array([[honest[0, 3] + 0.3, honest[1, 3], np.arctan2(honest[1, 0], honest[0, 0])]])
    fixed = np.array([True, True, False])
    errors = []
    for sigma in (10.0, 1e-4):
        factors = PoseFactors(
            T_base_cam=mount,
            odom_first=np.array([1]),
            odom_second=np.array([2]),
            odom_motion=wrong,
            odom_sigma=np.full((1, 3), sigma),
        )
        result = bundle_adjust(
            T_true,
            pts_true,
            obs,
            calibration=CALIB,
            scale_factor=SCALE,
            fixed_cameras=fixed,
            fixed_points=np.ones(len(pts_true), dtype=bool),
            factors=factors,
            max_evaluations=60,
        )
        errors.append(
            float(np.linalg.norm(invert_pose(result.T_cam_map[2])[:3, 3] - base[2][:3, 3]))
        )
    assert errors[0] < 0.01
    assert errors[1] > 0.2


def test_pose_factors_refuse_mismatched_arrays() -> None:
    with pytest.raises(InputError, match="differ in length"):
        PoseFactors(
            T_base_cam=np.eye(4), odom_first=np.array([0]), odom_second=np.zeros(0, np.int64)
        )
    with pytest.raises(InputError, match="positive sigmas"):
        PoseFactors(
            T_base_cam=np.eye(4),
            odom_first=np.array([0]),
            odom_second=np.array([1]),
            odom_motion=np.zeros((1, 3)),
            odom_sigma=np.zeros((1, 3)),
        )
