"""Whole-map bundle adjustment (gtsam): a drifted chain of keyframes and noisy points, observed
with pixel noise, is pulled back towards the truth; the first camera carries the map frame; on
a long chain it converges where the scipy solver of local BA does not (figures printed, ``-s``)."""

from __future__ import annotations

import numpy as np
import pytest
from test_bundle import (
    CALIB,
    SCALE,
    assert_base_pose,
    camera_without_observations,
    observe_all,
)

from robotstack.errors import InputError
from robotstack.localizers.visual.bundle import (
    Observations,
    PoseFactors,
    bundle_adjust,
    inlier_mask,
    squared_errors,
)
from robotstack.localizers.visual.full_bundle import full_bundle_adjust
from robotstack.localizers.visual.geometry3d import (
    invert_pose,
    params_to_pose,
)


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


def _drifted(rng: np.random.Generator, n_cam: int) -> tuple:
    """A strip scene with the poses drifted (each camera's error adds to the previous one's, a
    random walk along the chain) and the points perturbed by 0.1 m."""
    T_true, pts_true, obs = _strip(rng, n_cam)
    drift = np.cumsum(
        np.column_stack([rng.normal(0, 0.003, (n_cam, 3)), rng.normal(0, 0.02, (n_cam, 3))]),
        axis=0,
    )
    drift[0] = 0.0
    T0 = np.array([params_to_pose(d) @ T for d, T in zip(drift, T_true, strict=True)])
    pts0 = pts_true + rng.normal(0.0, 0.1, pts_true.shape)
    return T_true, pts_true, obs, T0, pts0


def test_full_bundle_adjust_reduces_drift_and_point_error() -> None:
    rng = np.random.default_rng(8)
    T_true, pts_true, obs, T0, pts0 = _drifted(rng, 40)
    assert len(obs) > 20_000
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


def test_full_bundle_adjust_keeps_the_floor() -> None:
    """With the floor prior, base_link heights end on the floor though the drifted start had
    them off by centimetres (scene turned so that the map's z is up, base_link = camera)."""
    rng = np.random.default_rng(3)
    _, _, obs, T0, pts0 = _drifted(rng, 12)
    # base_link: x along the optical x, y forward (optical z), z up (optical -y)
    T_base_cam = np.array([[1.0, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]])
    T0 = T0 @ invert_pose(T_base_cam)  # map = base_link of the first camera
    pts0 = pts0 @ T_base_cam[:3, :3].T
    factors = PoseFactors(T_base_cam=T_base_cam, floor_z_m=0.0, floor_sigma_m=0.005)
    result = full_bundle_adjust(
        T0, pts0, obs, calibration=CALIB, scale_factor=SCALE, factors=factors
    )
    height_before = np.abs(_centres(T0)[1:, 2])
    height_after = np.abs(_centres(result.T_cam_map)[1:, 2])
    assert height_before.max() > 0.03
    assert height_after.max() < 0.01


def test_gtsam_priors_place_a_camera_without_observations() -> None:
    """The floor and odometry factors as gtsam CustomFactors: as the scipy solver does in
    ``test_bundle``, the free camera ends where the odometry says, level on the floor."""
    T_cam_map, no_obs, factors, want = camera_without_observations()
    result = full_bundle_adjust(
        T_cam_map, np.zeros((1, 3)), no_obs, calibration=CALIB, scale_factor=SCALE, factors=factors
    )
    assert_base_pose(result.T_cam_map[1], factors, want)
    np.testing.assert_array_equal(result.T_cam_map[0], T_cam_map[0])
    assert result.final_cost < 1e-6 * result.initial_cost


@pytest.mark.slow
def test_full_bundle_adjust_converges_on_a_long_chain() -> None:
    """80 keyframes, ~80k observations: gtsam's exact steps take the drift out; scipy's
    inexact (LSMR) steps of local BA, given the same problem, stop far from it."""
    rng = np.random.default_rng(8)
    T_true, _, obs, T0, pts0 = _drifted(rng, 80)
    fixed = np.zeros(len(T0), dtype=bool)
    fixed[0] = True
    errors = {}
    for name, solve in (
        ("gtsam", lambda: full_bundle_adjust(T0, pts0, obs, calibration=CALIB, scale_factor=SCALE)),
        (
            "scipy",
            lambda: bundle_adjust(
                T0,
                pts0,
                obs,
                calibration=CALIB,
                scale_factor=SCALE,
                fixed_cameras=fixed,
                max_evaluations=60,
                robust_rounds=3,
            ),
        ),
    ):
        result = solve()
        err = np.linalg.norm(_centres(result.T_cam_map) - _centres(T_true), axis=1)
        errors[name] = err.max()
        print(
            f"\nlong chain, {len(T0)} keyframes, {len(obs)} obs, {name}: camera centre error "
            f"max {err.max():.3f} m, RMS {np.sqrt(np.mean(err**2)):.3f} m; cost "
            f"{result.final_cost:.1f}, {result.n_evaluations} iterations/evaluations"
        )
    before = np.linalg.norm(_centres(T0) - _centres(T_true), axis=1).max()
    assert errors["gtsam"] < 0.15 * before
    assert errors["gtsam"] < 0.5 * errors["scipy"]
