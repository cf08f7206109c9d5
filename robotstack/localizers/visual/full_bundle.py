"""Whole-map bundle adjustment on gtsam: the residual model of :mod:`.bundle` as a factor graph.

Variables are the cameras' ``T_map_cam`` (``gtsam.Pose3``, right-multiplied increments) and
the map points (``gtsam.Point3``, map frame, m). Each observation is a
``GenericStereoFactor3D`` (u_l, u_r, v) or, without a stereo match, a
``GenericProjectionFactorCal3_S2`` (u, v), with an isotropic sigma of ``scale_factor ** octave``
px and a Huber kernel on the norm of its whitened error (threshold √χ²: 5.991 mono, 7.815
stereo), as :func:`.bundle.bundle_adjust` weighs them. The floor and odometry priors of
:class:`.bundle.PoseFactors` are ``gtsam.CustomFactor`` with analytic Jacobians. Solved by
``LevenbergMarquardtOptimizer`` (sparse Cholesky with a COLAMD ordering: exact steps, which is
what lets a correction spread along a chain of a few hundred keyframes converge; scipy's
inexact LSMR steps in :mod:`.bundle` do not, see docs/visual-mapping.md "Optimizer").

A fixed camera is held by a prior of :data:`FIXED_SIGMA` (``NonlinearEqualityPose3`` made LM
about three times slower on the mapper's problems) and returned exactly as given.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gtsam
import numpy as np
from numpy.typing import NDArray

from robotstack.errors import InputError
from robotstack.geometry import wrap_angles
from robotstack.localizers.visual.bundle import (
    BundleResult,
    Observations,
    PoseFactors,
    bundle_cost,
    check_problem,
    skew,
)
from robotstack.localizers.visual.geometry3d import invert_pose
from robotstack.localizers.visual.loop_closing import relative, relative_jacobians
from robotstack.localizers.visual.pose_solver import CHI2_MONO, CHI2_STEREO
from robotstack.stereo import StereoCalibration

#: Prior sigma (rad, m) of the pose increment that holds a fixed camera.
FIXED_SIGMA = 1e-6

_E1 = np.array([1.0, 0.0, 0.0])
_E3 = np.array([0.0, 0.0, 1.0])
_ONE, _TWO = np.array([0]), np.array([1])

ErrorFunction = Callable[[Any, Any, Any], NDArray[np.float64]]


def full_bundle_adjust(
    T_cam_map: NDArray[np.float64],
    points: NDArray[np.float64],
    obs: Observations,
    *,
    calibration: StereoCalibration,
    scale_factor: float,
    factors: PoseFactors | None = None,
    max_iterations: int = 100,
) -> BundleResult:
    """Whole-map bundle adjustment (after loop closing): every keyframe pose ``T_cam_map``
    (K, 4, 4, map → camera) and every point (P, 3, map frame, m) is refined, except camera 0,
    which carries the map frame and is held fixed. Same residuals, Huber weighting and
    factors as :func:`.bundle.bundle_adjust`; ``n_evaluations`` of the result counts LM
    iterations."""
    T_cam_map = np.asarray(T_cam_map, dtype=np.float64)
    if len(T_cam_map) < 2:
        raise InputError("full bundle adjustment needs at least two cameras", field="T_cam_map")
    fixed = np.zeros(len(T_cam_map), dtype=bool)
    fixed[0] = True
    return gtsam_bundle_adjust(
        T_cam_map,
        points,
        obs,
        calibration=calibration,
        scale_factor=scale_factor,
        fixed_cameras=fixed,
        factors=factors,
        max_iterations=max_iterations,
    )


def gtsam_bundle_adjust(
    T_cam_map: NDArray[np.float64],
    points: NDArray[np.float64],
    obs: Observations,
    *,
    calibration: StereoCalibration,
    scale_factor: float,
    fixed_cameras: NDArray[np.bool_],
    factors: PoseFactors | None = None,
    max_iterations: int = 100,
) -> BundleResult:
    """The problem of :func:`.bundle.bundle_adjust` (all points free; points without an
    observation are returned as given) solved by gtsam's Levenberg-Marquardt, at most
    ``max_iterations``; costs before and after are :func:`.bundle.bundle_cost`."""
    T_cam_map = np.asarray(T_cam_map, dtype=np.float64)
    points = np.asarray(points, dtype=np.float64)
    check_problem(len(T_cam_map), len(points), obs, fixed_cameras, np.zeros(len(points), bool))

    def cost(T: NDArray[np.float64], pts: NDArray[np.float64]) -> float:
        return bundle_cost(
            T,
            pts,
            obs,
            calibration=calibration,
            scale_factor=scale_factor,
            fixed_cameras=fixed_cameras,
            factors=factors,
        )

    graph, values = _graph(
        T_cam_map,
        points,
        obs,
        calibration=calibration,
        scale_factor=scale_factor,
        fixed_cameras=fixed_cameras,
    )
    if factors is not None:
        _add_priors(graph, factors, fixed_cameras)
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(max_iterations)
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    result = optimizer.optimize()
    T_out = T_cam_map.copy()
    for k in np.flatnonzero(~fixed_cameras).tolist():
        T_out[k] = invert_pose(result.atPose3(_camera(k)).matrix())
    pts_out = points.copy()
    for j in np.unique(obs.point).tolist():
        pts_out[j] = result.atPoint3(_point(j))
    return BundleResult(
        T_out,
        pts_out,
        cost(T_cam_map, points),
        cost(T_out, pts_out),
        int(optimizer.iterations()),
    )


def _camera(k: int) -> int:
    return int(gtsam.symbol("x", k))


def _point(j: int) -> int:
    return int(gtsam.symbol("l", j))


def _graph(
    T_cam_map: NDArray[np.float64],
    points: NDArray[np.float64],
    obs: Observations,
    *,
    calibration: StereoCalibration,
    scale_factor: float,
    fixed_cameras: NDArray[np.bool_],
) -> tuple[Any, Any]:
    """Reprojection factors, fixed-camera priors and initial values."""
    c = calibration
    stereo_K = gtsam.Cal3_S2Stereo(c.fx, c.fy, 0.0, c.cx, c.cy, c.baseline_m)
    mono_K = gtsam.Cal3_S2(c.fx, c.fy, 0.0, c.cx, c.cy)
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    hold = gtsam.noiseModel.Isotropic.Sigma(6, FIXED_SIGMA)
    for k, T in enumerate(T_cam_map):
        pose = gtsam.Pose3(invert_pose(T))
        values.insert(_camera(k), pose)
        if fixed_cameras[k]:
            graph.add(gtsam.PriorFactorPose3(_camera(k), pose, hold))
    for j in np.unique(obs.point).tolist():  # a point nothing observes is no variable
        values.insert(_point(j), np.array(points[j], dtype=np.float64))
    kernels = {
        2: gtsam.noiseModel.mEstimator.Huber.Create(float(np.sqrt(CHI2_MONO))),
        3: gtsam.noiseModel.mEstimator.Huber.Create(float(np.sqrt(CHI2_STEREO))),
    }
    models: dict[tuple[int, int], Any] = {}
    stereo = np.isfinite(obs.right_x_px)
    for i in range(len(obs)):
        dim = 3 if stereo[i] else 2
        key = (int(obs.octave[i]), dim)
        if key not in models:
            sigma = float(scale_factor ** key[0])
            models[key] = gtsam.noiseModel.Robust.Create(
                kernels[dim], gtsam.noiseModel.Isotropic.Sigma(dim, sigma)
            )
        u, v = float(obs.uv_px[i, 0]), float(obs.uv_px[i, 1])
        cam, pt = _camera(int(obs.camera[i])), _point(int(obs.point[i]))
        if stereo[i]:
            measured = gtsam.StereoPoint2(u, float(obs.right_x_px[i]), v)
            graph.add(gtsam.GenericStereoFactor3D(measured, models[key], cam, pt, stereo_K))
        else:
            graph.add(
                gtsam.GenericProjectionFactorCal3_S2(np.array([u, v]), models[key], cam, pt, mono_K)
            )
    return graph, values


def _add_priors(graph: Any, factors: PoseFactors, fixed_cameras: NDArray[np.bool_]) -> None:
    """The floor prior on every free camera and the odometry factors touching a free one."""
    T_cam_base = gtsam.Pose3(invert_pose(factors.T_base_cam))
    unit = gtsam.noiseModel.Unit.Create(3)
    if factors.floor_sigma_m is not None:
        error = _floor_error(
            T_cam_base, factors.floor_z_m, factors.floor_sigma_m, factors.tilt_sigma_rad
        )
        for k in np.flatnonzero(~fixed_cameras).tolist():
            graph.add(gtsam.CustomFactor(unit, [_camera(k)], error))
    for a, b, motion, sigma in zip(
        factors.odom_first.tolist(),
        factors.odom_second.tolist(),
        factors.odom_motion,
        factors.odom_sigma,
        strict=True,
    ):
        if not (fixed_cameras[a] and fixed_cameras[b]):
            error = _odometry_error(T_cam_base, motion, sigma)
            graph.add(gtsam.CustomFactor(unit, [_camera(a), _camera(b)], error))


def _floor_error(C: Any, z0: float, sigma_z: float, sigma_tilt: float) -> ErrorFunction:
    """Floor residuals of :class:`.bundle.PoseFactors` on base_link ``B = X · C`` of one camera
    pose ``X``; a right increment ``xi`` of ``X`` moves ``B`` by ``Ad(C⁻¹) xi``."""
    adjoint = C.inverse().AdjointMap()

    def error(this: Any, values: Any, H: Any) -> NDArray[np.float64]:
        B = values.atPose3(this.keys()[0]).compose(C)
        R = B.rotation().matrix()
        z = B.translation()[2]
        r = np.array([(z - z0) / sigma_z, R[0, 2] / sigma_tilt, R[1, 2] / sigma_tilt])
        if H is not None:
            J = np.zeros((3, 6))
            J[0, 3:] = R[2] / sigma_z
            J[1:, :3] = -(R @ skew(_E3[None])[0])[:2] / sigma_tilt
            H[0] = J @ adjoint
        return r

    return error


def _planar(B: Any) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(x, y, yaw) of a base_link ``Pose3`` and its 3x6 derivative by ``B``'s right increment."""
    R = B.rotation().matrix()
    t = B.translation()
    b = R[:, 0]
    P = np.zeros((3, 6))
    P[:2, 3:] = R[:2]
    db = -R @ skew(_E1[None])[0]
    P[2, :3] = (b[0] * db[1] - b[1] * db[0]) / max(b[0] ** 2 + b[1] ** 2, 1e-12)
    return np.array([t[0], t[1], np.arctan2(b[1], b[0])]), P


def _odometry_error(
    C: Any, motion: NDArray[np.float64], sigma: NDArray[np.float64]
) -> ErrorFunction:
    """One odometry factor of :class:`.bundle.PoseFactors` between two camera poses."""
    adjoint = C.inverse().AdjointMap()

    def error(this: Any, values: Any, H: Any) -> NDArray[np.float64]:
        first, second = this.keys()
        pa, Pa = _planar(values.atPose3(first).compose(C))
        pb, Pb = _planar(values.atPose3(second).compose(C))
        poses = np.array([pa, pb])
        diff = relative(poses, _ONE, _TWO)[0] - motion
        diff[2] = wrap_angles(diff[2:])[0]
        if H is not None:
            Ja, Jb = relative_jacobians(poses, _ONE, _TWO)
            H[0] = (Ja[0] @ Pa @ adjoint) / sigma[:, None]
            H[1] = (Jb[0] @ Pb @ adjoint) / sigma[:, None]
        return np.asarray(diff / sigma)

    return error
