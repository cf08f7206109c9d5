"""Bundle adjustment of keyframe poses and map points with stereo reprojection residuals.

Each observation of a map point in a keyframe contributes the residuals ``(u_l, v)`` of its
left-image keypoint and, where the keypoint has a stereo match, ``u_r`` (the right-image x,
``u_l - fx * baseline_m / depth``), all in pixels divided by the keypoint's pyramid scale
(``scale_factor ** octave``), as ORB-SLAM2 weights them. The solver is scipy's
``least_squares`` (trust region reflective, LSMR) with the sparse Jacobian pattern given as
``jac_sparsity``, so the finite-difference Jacobian costs a handful of residual evaluations
however large the window. The Huber loss is applied per observation (on the norm of its 2 or 3
weighted residuals, threshold the square root of the chi-square gate) by iteratively reweighted
least squares: a few rounds, each a plain least-squares solve with the Huber weights of the
previous round's solution. (scipy's own ``loss="huber"`` acts per residual component and, with
LSMR, stalls on bundle adjustment problems: its zero curvature in the linear part leaves the
steps ill-conditioned.) Poses are optimised as ``T_cam_map`` (map → camera); points live in the
map frame (m).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.sparse import coo_matrix

from robotstack.errors import InputError
from robotstack.geometry import wrap_angles
from robotstack.localizers.visual.geometry3d import (
    pose_to_params,
    rotvecs_to_matrices,
)
from robotstack.localizers.visual.loop_closing import relative
from robotstack.localizers.visual.pose_solver import CHI2_MONO, CHI2_STEREO
from robotstack.stereo import StereoCalibration

#: Inner LSMR iterations per trust-region step.
LSMR_MAX_ITERATIONS = 50
#: Depth (m) below which a projected point counts as behind the camera.
MIN_DEPTH_M = 1e-3


@dataclass(frozen=True)
class Observations:
    """Observations of points in cameras, one row each (O rows).

    ``camera`` (O,) index into the pose array; ``point`` (O,) index into the point array;
    ``uv_px`` (O, 2) left-image keypoint; ``right_x_px`` (O,) right-image x or NaN (mono);
    ``octave`` (O,) pyramid level (weights the residuals by ``scale_factor ** -octave``).
    """

    camera: NDArray[np.int64]
    point: NDArray[np.int64]
    uv_px: NDArray[np.float64]
    right_x_px: NDArray[np.float64]
    octave: NDArray[np.int64]

    def __post_init__(self) -> None:
        n = len(self.camera)
        for name in ("point", "uv_px", "right_x_px", "octave"):
            if len(getattr(self, name)) != n:
                raise InputError(f"has {len(getattr(self, name))} rows, expected {n}", field=name)

    def __len__(self) -> int:
        return len(self.camera)


def project(
    rotations: NDArray[np.float64],
    translations: NDArray[np.float64],
    points: NDArray[np.float64],
    calibration: StereoCalibration,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Project map points through per-row ``T_cam_map`` (``rotations`` (N,3,3), ``translations``
    (N,3)) and return ``(uv_px (N,2), right_x_px (N,), depth_m (N,))``."""
    cam = np.einsum("nij,nj->ni", rotations, points) + translations
    depth = cam[:, 2]
    z = np.maximum(depth, MIN_DEPTH_M)
    u = calibration.fx * cam[:, 0] / z + calibration.cx
    v = calibration.fy * cam[:, 1] / z + calibration.cy
    right = u - calibration.fx * calibration.baseline_m / z
    return np.stack([u, v], axis=1), right, depth


def squared_errors(
    T_cam_map: NDArray[np.float64],
    points: NDArray[np.float64],
    obs: Observations,
    calibration: StereoCalibration,
    scale_factor: float,
) -> NDArray[np.float64]:
    """Scale-weighted squared reprojection error of each observation (compare with
    :data:`CHI2_MONO` / :data:`CHI2_STEREO`); ``inf`` for points behind the camera."""
    uv, right, depth = project(
        T_cam_map[obs.camera, :3, :3], T_cam_map[obs.camera, :3, 3], points[obs.point], calibration
    )
    inv_sigma = scale_factor ** (-obs.octave.astype(np.float64))
    err = np.sum((uv - obs.uv_px) ** 2, axis=1)
    stereo = np.isfinite(obs.right_x_px)
    err[stereo] += (right[stereo] - obs.right_x_px[stereo]) ** 2
    err = err * inv_sigma**2
    err[depth <= MIN_DEPTH_M] = np.inf
    return np.asarray(err, dtype=np.float64)


def inlier_mask(
    T_cam_map: NDArray[np.float64],
    points: NDArray[np.float64],
    obs: Observations,
    calibration: StereoCalibration,
    scale_factor: float,
) -> NDArray[np.bool_]:
    """Observations within the chi-square 95 % gate (mono 2 dof, stereo 3 dof)."""
    err = squared_errors(T_cam_map, points, obs, calibration, scale_factor)
    gate = np.where(np.isfinite(obs.right_x_px), CHI2_STEREO, CHI2_MONO)
    return np.asarray(err < gate, dtype=np.bool_)


@dataclass(frozen=True)
class PoseFactors:
    """Priors on the base_link poses of the cameras, for a robot driving on one floor with wheel
    odometry (all optional; ``T_base_cam`` maps the camera optical frame into base_link).

    - Floor: every free camera's base_link lies at height ``floor_z_m`` (m, map frame) with its
      z axis along the map's: residuals ``(z - floor_z_m) / floor_sigma_m`` and the map-frame x
      and y components of the base z axis over ``tilt_sigma_rad``. ``floor_sigma_m = None``
      turns them off.
    - Odometry: factor ``i`` says that base_link of camera ``odom_second[i]`` lies at the planar
      motion ``odom_motion[i]`` = (dx m, dy m, dyaw rad), expressed in the base_link frame of
      camera ``odom_first[i]``, with standard deviations ``odom_sigma[i]`` (3 per factor).
    """

    T_base_cam: NDArray[np.float64]
    floor_z_m: float = 0.0
    floor_sigma_m: float | None = None
    tilt_sigma_rad: float = 0.002
    odom_first: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    odom_second: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    odom_motion: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    odom_sigma: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))

    def __post_init__(self) -> None:
        n = len(self.odom_first)
        if len(self.odom_second) != n or self.odom_motion.shape != (n, 3):
            raise InputError("odometry factors: first, second and motion differ in length")
        if self.odom_sigma.shape != (n, 3) or np.any(self.odom_sigma <= 0):
            raise InputError("odometry factors need (N, 3) positive sigmas", field="odom_sigma")
        if self.floor_sigma_m is not None and not (
            self.floor_sigma_m > 0 and self.tilt_sigma_rad > 0
        ):
            raise InputError("floor sigmas must be positive", field="floor_sigma_m")


@dataclass(frozen=True)
class BundleResult:
    """Result of :func:`bundle_adjust`: optimised ``T_cam_map`` (K,4,4) and ``points`` (P,3),
    robust costs before and after, and the solver's evaluation count."""

    T_cam_map: NDArray[np.float64]
    points: NDArray[np.float64]
    initial_cost: float
    final_cost: float
    n_evaluations: int


def bundle_adjust(
    T_cam_map: NDArray[np.float64],
    points: NDArray[np.float64],
    obs: Observations,
    *,
    calibration: StereoCalibration,
    scale_factor: float,
    fixed_cameras: NDArray[np.bool_],
    fixed_points: NDArray[np.bool_] | None = None,
    max_evaluations: int = 30,
    robust_rounds: int = 2,
    factors: PoseFactors | None = None,
) -> BundleResult:
    """Jointly refine the free camera poses and free points (robust, sparse).

    ``T_cam_map`` (K, 4, 4) map → camera poses; ``points`` (P, 3) map-frame positions (m);
    ``fixed_cameras`` (K,) poses held constant (at least one is needed to fix the gauge unless
    every point is fixed); ``fixed_points`` (P,) points held constant (default: none);
    ``max_evaluations``: residual evaluations in all (Jacobian evaluations not counted);
    ``robust_rounds``: Huber reweighting rounds; ``factors``: floor and odometry priors on the
    cameras' base_link poses (:class:`PoseFactors`; plain least squares, not reweighted). Costs
    are the Huber cost of the scale-weighted errors plus the priors' squared residuals, before
    and after.
    """
    T_cam_map = np.asarray(T_cam_map, dtype=np.float64)
    points = np.asarray(points, dtype=np.float64)
    n_cam, n_pt = len(T_cam_map), len(points)
    fixed_points = np.zeros(n_pt, dtype=bool) if fixed_points is None else fixed_points
    if len(fixed_cameras) != n_cam or len(fixed_points) != n_pt:
        raise InputError("fixed masks do not match the number of cameras / points")
    if not np.any(fixed_cameras) and not np.all(fixed_points):
        raise InputError("fix at least one camera: the gauge is free", field="fixed_cameras")
    if len(obs) and (obs.camera.max() >= n_cam or obs.point.max() >= n_pt):
        raise InputError("observation indexes a camera or point that does not exist")

    free_cam = np.flatnonzero(~fixed_cameras)
    free_pt = np.flatnonzero(~fixed_points)
    cam_col = np.full(n_cam, -1, dtype=np.int64)
    cam_col[free_cam] = np.arange(len(free_cam)) * 6
    pt_col = np.full(n_pt, -1, dtype=np.int64)
    pt_col[free_pt] = len(free_cam) * 6 + np.arange(len(free_pt)) * 3
    n_params = len(free_cam) * 6 + len(free_pt) * 3
    if n_params == 0 or (len(obs) == 0 and factors is None):
        return BundleResult(T_cam_map.copy(), points.copy(), 0.0, 0.0, 0)

    # Cameras are parametrised by (rotation vector of R_cam_map, centre in the map): a rotation
    # then leaves the centre in place, which conditions the problem far better than (r, t).
    rotvecs = np.array([pose_to_params(T)[:3] for T in T_cam_map])
    base_rot = T_cam_map[:, :3, :3].copy()
    base_t = T_cam_map[:, :3, 3].copy()
    centres = -np.einsum("nji,nj->ni", base_rot, base_t)
    x0 = np.concatenate(
        [
            np.concatenate([rotvecs[free_cam], centres[free_cam]], axis=1).ravel(),
            points[free_pt].ravel(),
        ]
    )
    stereo = np.isfinite(obs.right_x_px)
    stereo_idx = np.flatnonzero(stereo)
    weight = scale_factor ** (-obs.octave.astype(np.float64))
    n_obs = len(obs)

    def unpack(
        x: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        rot = base_rot.copy()
        trans = base_t.copy()
        if len(free_cam):
            cam_params = x[: len(free_cam) * 6].reshape(-1, 6)
            rot[free_cam] = rotvecs_to_matrices(cam_params[:, :3])
            trans[free_cam] = -np.einsum("nij,nj->ni", rot[free_cam], cam_params[:, 3:])
        pts = points.copy()
        if len(free_pt):
            pts[free_pt] = x[len(free_cam) * 6 :].reshape(-1, 3)
        return rot, trans, pts

    prior_terms = _prior_terms(factors, fixed_cameras)

    def residuals(x: NDArray[np.float64]) -> NDArray[np.float64]:
        rot, trans, pts = unpack(x)
        uv, right, _ = project(rot[obs.camera], trans[obs.camera], pts[obs.point], calibration)
        r_uv = (uv - obs.uv_px) * weight[:, None]
        r_right = (right[stereo] - obs.right_x_px[stereo]) * weight[stereo]
        r_prior = _prior_residuals(factors, rot, trans, prior_terms)
        return np.concatenate([r_uv.ravel(), r_right, r_prior])

    n_reproj = 2 * n_obs + len(stereo_idx)
    sparsity = _jacobian_sparsity(
        obs,
        cam_col=cam_col,
        pt_col=pt_col,
        stereo_idx=stereo_idx,
        n_obs=n_obs,
        n_params=n_params,
        prior_rows=_prior_rows(factors, prior_terms),
    )
    row_obs = np.concatenate([np.repeat(np.arange(n_obs), 2), stereo_idx])
    gate = np.where(stereo, CHI2_STEREO, CHI2_MONO)

    def huber_weights(x: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
        r = residuals(x)
        chi2 = np.bincount(row_obs, weights=r[:n_reproj] ** 2, minlength=n_obs)
        norm = np.sqrt(chi2)
        delta = np.sqrt(gate)
        cost = float(np.sum(np.where(norm <= delta, chi2, 2.0 * delta * norm - gate)))
        cost += float(np.sum(r[n_reproj:] ** 2))
        w = np.where(norm <= delta, 1.0, np.sqrt(delta / np.maximum(norm, 1e-12)))
        return np.concatenate([w[row_obs], np.ones(len(r) - n_reproj)]), cost

    x = x0
    row_weight, initial = huber_weights(x)
    n_eval = 0
    for _ in range(robust_rounds):
        budget = max_evaluations - n_eval
        if budget <= 0:
            break
        w = row_weight
        result = least_squares(
            lambda v, w=w: residuals(v) * w,
            x,
            jac_sparsity=sparsity,
            method="trf",
            tr_solver="lsmr",
            # Inexact trust-region steps: capping LSMR's iterations costs no accuracy at the
            # end (the outer iterations correct it) and is several times faster on local windows.
            tr_options={"maxiter": LSMR_MAX_ITERATIONS},
            x_scale="jac",
            ftol=1e-4,
            max_nfev=budget,
        )
        n_eval += int(result.nfev)
        x = result.x
        row_weight, final = huber_weights(x)
    rot, trans, pts = unpack(x)
    out = np.tile(np.eye(4), (n_cam, 1, 1))
    out[:, :3, :3] = rot
    out[:, :3, 3] = trans
    return BundleResult(out, pts, initial, final, n_eval)


def _prior_terms(
    factors: PoseFactors | None, fixed_cameras: NDArray[np.bool_]
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Cameras with a floor prior (the free ones, when the floor is on) and the odometry
    factors that involve at least one free camera."""
    if factors is None:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    floor = (
        np.flatnonzero(~fixed_cameras).astype(np.int64)
        if factors.floor_sigma_m is not None
        else np.zeros(0, np.int64)
    )
    loose = ~(fixed_cameras[factors.odom_first] & fixed_cameras[factors.odom_second])
    return floor, np.flatnonzero(loose).astype(np.int64)


def base_poses(
    T_base_cam: NDArray[np.float64], rot: NDArray[np.float64], trans: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """base_link poses ``(R_map_base (K,3,3), p_map_base (K,3))`` of cameras given by their
    ``T_cam_map`` rotations (K,3,3) and translations (K,3)."""
    T_cam_base = np.linalg.inv(T_base_cam)
    R_map_cam = np.transpose(rot, (0, 2, 1))
    centre = -np.einsum("nij,nj->ni", R_map_cam, trans)
    position = np.einsum("nij,j->ni", R_map_cam, T_cam_base[:3, 3]) + centre
    return R_map_cam @ T_cam_base[:3, :3], position


def planar_motion(
    R: NDArray[np.float64],
    p: NDArray[np.float64],
    first: NDArray[np.int64],
    second: NDArray[np.int64],
) -> NDArray[np.float64]:
    """(N, 3) planar motion (dx m, dy m, dyaw rad) of base_link ``second`` in the frame of
    base_link ``first``, from rotations ``R`` (K, 3, 3) and positions ``p`` (K, 3) (yaw from
    the rotation's x axis; :func:`.loop_closing.relative`)."""
    poses = np.column_stack([p[:, 0], p[:, 1], np.arctan2(R[:, 1, 0], R[:, 0, 0])])
    return relative(poses, first, second)


def _prior_residuals(
    factors: PoseFactors | None,
    rot: NDArray[np.float64],
    trans: NDArray[np.float64],
    terms: tuple[NDArray[np.int64], NDArray[np.int64]],
) -> NDArray[np.float64]:
    """Weighted floor (3 per camera) and odometry (3 per factor) residuals."""
    floor, rows = terms
    if factors is None or (len(floor) == 0 and len(rows) == 0):
        return np.zeros(0)
    R, p = base_poses(factors.T_base_cam, rot, trans)
    out = []
    if len(floor):
        assert factors.floor_sigma_m is not None
        out.append((p[floor, 2] - factors.floor_z_m) / factors.floor_sigma_m)
        out.append(R[floor, 0, 2] / factors.tilt_sigma_rad)
        out.append(R[floor, 1, 2] / factors.tilt_sigma_rad)
    if len(rows):
        motion = planar_motion(R, p, factors.odom_first[rows], factors.odom_second[rows])
        diff = motion - factors.odom_motion[rows]
        diff[:, 2] = wrap_angles(diff[:, 2])
        out.append((diff / factors.odom_sigma[rows]).ravel())
    return np.concatenate(out)


def _prior_rows(
    factors: PoseFactors | None, terms: tuple[NDArray[np.int64], NDArray[np.int64]]
) -> list[NDArray[np.int64]]:
    """The cameras each prior residual row depends on (one or two), row by row, in the order
    of :func:`_prior_residuals`: (R,) for floor rows, then (R, 2) for odometry rows."""
    floor, rows = terms
    if factors is None:
        return []
    out = [np.tile(floor, 3)] if len(floor) else []
    if len(rows):
        pairs = np.column_stack([factors.odom_first[rows], factors.odom_second[rows]])
        out.append(np.repeat(pairs, 3, axis=0))
    return out


def _jacobian_sparsity(
    obs: Observations,
    *,
    cam_col: NDArray[np.int64],
    pt_col: NDArray[np.int64],
    stereo_idx: NDArray[np.int64],
    n_obs: int,
    n_params: int,
    prior_rows: list[NDArray[np.int64]],
) -> coo_matrix:
    """Which parameters each residual row depends on: its camera's 6 and its point's 3; a
    prior row its camera's (or its two cameras') 6."""
    row_obs = np.concatenate([np.repeat(np.arange(n_obs), 2), stereo_idx])
    rows_all = np.arange(len(row_obs))
    rows: list[NDArray[np.int64]] = []
    cols: list[NDArray[np.int64]] = []
    cam_of_row = cam_col[obs.camera[row_obs]]
    pt_of_row = pt_col[obs.point[row_obs]]
    has_cam = cam_of_row >= 0
    has_pt = pt_of_row >= 0
    for k in range(6):
        rows.append(rows_all[has_cam])
        cols.append(cam_of_row[has_cam] + k)
    for k in range(3):
        rows.append(rows_all[has_pt])
        cols.append(pt_of_row[has_pt] + k)
    n_rows = len(row_obs)
    for block in prior_rows:
        cams = block.reshape(len(block), -1)
        index = np.arange(n_rows, n_rows + len(block))
        n_rows += len(block)
        for j in range(cams.shape[1]):
            col = cam_col[cams[:, j]]
            free = col >= 0
            for k in range(6):
                rows.append(index[free])
                cols.append(col[free] + k)
    r = np.concatenate(rows)
    c = np.concatenate(cols)
    return coo_matrix((np.ones(len(r), dtype=np.int8), (r, c)), shape=(n_rows, n_params))
