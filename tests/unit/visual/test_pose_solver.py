"""Motion-only pose refinement: convergence from a perturbed pose, outlier rejection; the seeded
PnP RANSAC."""

from __future__ import annotations

import cv2
import numpy as np

from robotstack.localizers.visual.geometry3d import rotvec_to_matrix
from robotstack.localizers.visual.matching import project
from robotstack.localizers.visual.pose_solver import pnp_ransac, refine_pose
from robotstack.stereo import StereoCalibration

CALIB = StereoCalibration(640, 480, 400.0, 400.0, 320.0, 240.0, 0.12)


def scene(seed: int, n: int = 300):
    rng = np.random.default_rng(seed)
    xyz = np.column_stack([rng.uniform(-3, 3, n), rng.uniform(-2, 2, n), rng.uniform(2, 8, n)])
    T = np.eye(4)
    T[:3, :3] = rotvec_to_matrix(np.array([0.02, -0.05, 0.01]))
    T[:3, 3] = [0.1, -0.05, 0.2]
    proj = project(T, xyz, CALIB)
    octave = rng.integers(0, 4, n)
    noise = rng.normal(0, 0.3, (n, 2)) * 1.2 ** octave[:, None]
    uv = proj.uv_px + noise
    right = proj.right_u_px + noise[:, 0]
    right[rng.random(n) < 0.3] = np.nan  # some keypoints without a stereo match
    return T, xyz, uv, right, octave


def perturbed(T: np.ndarray) -> np.ndarray:
    step = np.eye(4)
    step[:3, :3] = rotvec_to_matrix(np.array([0.03, 0.02, -0.02]))
    step[:3, 3] = [0.15, -0.1, 0.3]
    return step @ T


def test_converges_from_a_perturbed_pose() -> None:
    T, xyz, uv, right, octave = scene(1)
    fit = refine_pose(perturbed(T), xyz, uv, right, octave, calibration=CALIB, scale_factor=1.2)
    assert np.abs(fit.T_cam_map[:3, 3] - T[:3, 3]).max() < 0.01
    assert np.abs(fit.T_cam_map[:3, :3] - T[:3, :3]).max() < 1e-3
    assert fit.inliers.mean() > 0.9
    assert set(np.unique(fit.components)) == {2, 3}


def test_rejects_outliers() -> None:
    T, xyz, uv, right, octave = scene(2)
    rng = np.random.default_rng(3)
    bad = rng.random(len(xyz)) < 0.25
    uv[bad] = rng.uniform([0, 0], [640, 480], (int(bad.sum()), 2))
    right[bad] = np.nan
    fit = refine_pose(perturbed(T), xyz, uv, right, octave, calibration=CALIB, scale_factor=1.2)
    assert np.abs(fit.T_cam_map[:3, 3] - T[:3, 3]).max() < 0.02
    assert np.mean(fit.inliers[bad]) < 0.05
    assert np.mean(fit.inliers[~bad]) > 0.9


def test_points_behind_the_camera_are_outliers() -> None:
    T, xyz, uv, right, octave = scene(4, n=50)
    xyz = xyz.copy()
    xyz[:5, 2] = -3.0
    fit = refine_pose(T, xyz, uv, right, octave, calibration=CALIB, scale_factor=1.2)
    assert not fit.inliers[:5].any()
    assert np.all(np.isinf(fit.chi2[:5]))


def test_pnp_ransac_is_seeded_and_refuses_too_few_inliers() -> None:
    T, xyz, clean, _, _ = scene(4)
    rng = np.random.default_rng(5)
    bad = rng.random(len(xyz)) < 0.4
    uv = clean.copy()
    uv[bad] += rng.uniform(-80, 80, (int(bad.sum()), 2))  # 40 % outliers
    first = pnp_ransac(xyz, uv, CALIB.K, iterations=100, reprojection_px=3.0, min_inliers=10)
    cv2.randu(np.zeros((50, 50)), 0.0, 1.0)  # moves the thread's RNG
    again = pnp_ransac(xyz, uv, CALIB.K, iterations=100, reprojection_px=3.0, min_inliers=10)
    assert first is not None and again is not None
    assert np.array_equal(first[0], again[0])  # the same draws whatever ran before
    assert np.array_equal(first[1], again[1])
    assert np.linalg.norm(first[0][:3, 3] - T[:3, 3]) < 0.05
    assert np.all(np.abs(uv - clean)[first[1]].max(axis=1) < 10)  # no gross outlier kept
    guided = pnp_ransac(
        xyz, uv, CALIB.K, iterations=100, reprojection_px=3.0, min_inliers=10, guess=perturbed(T)
    )
    assert guided is not None and np.linalg.norm(guided[0][:3, 3] - T[:3, 3]) < 0.05
    assert (
        pnp_ransac(xyz, uv, CALIB.K, iterations=100, reprojection_px=3.0, min_inliers=len(xyz))
        is None
    )


def test_p3p_minimal_sets_find_weak_poses_more_often() -> None:
    """At 35 % inliers and 100 iterations a draw of 4 is all inliers far more often than a
    draw of 5: over 20 scenes P3P finds the pose in most, EPnP in a minority."""
    found = {False: 0, True: 0}
    for seed in range(20):
        T, xyz, uv, _, _ = scene(seed, n=40)
        rng = np.random.default_rng(100 + seed)
        bad = rng.random(len(xyz)) > 0.35
        uv = uv.copy()
        uv[bad] = rng.uniform([0, 0], [640, 480], (int(bad.sum()), 2))
        for p3p in (False, True):
            got = pnp_ransac(
                xyz, uv, CALIB.K, iterations=100, reprojection_px=3.0, min_inliers=8, p3p=p3p
            )
            found[p3p] += got is not None and np.linalg.norm(got[0][:3, 3] - T[:3, 3]) < 0.05
    assert found[True] >= 14
    assert found[False] <= 10
