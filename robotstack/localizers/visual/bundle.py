"""Bundle adjustment of keyframe poses and map points with stereo reprojection residuals.

Each observation of a map point in a keyframe contributes the residuals ``(u_l, v)`` of its
left-image keypoint and, where the keypoint has a stereo match, ``u_r`` (the right-image x,
``u_l - fx * baseline_m / depth``), all in pixels divided by the keypoint's pyramid scale
(``scale_factor ** octave``), as ORB-SLAM2 weights them. Floor and wheel-odometry priors on the
cameras' base_link poses (:class:`PoseFactors`) join the same problem.

The solver is scipy's ``least_squares`` (trust region reflective, LSMR) with an analytic sparse
Jacobian: every residual block (stereo u, v, u_r; mono u, v; floor; odometry) has its
derivatives written out, so one Jacobian costs about one residual evaluation. The Huber loss is
applied per observation (on the norm of its 2 or 3 weighted residuals, threshold the square
root of the chi-square gate) by iteratively reweighted least squares: a few rounds, each a plain
least-squares solve with the Huber weights of the previous round's solution. (scipy's own
``loss="huber"`` acts per residual component and, with LSMR, stalls on bundle adjustment
problems: its zero curvature in the linear part leaves the steps ill-conditioned.)

Parametrisation: a camera ``T_cam_map`` (map → camera) is ``(omega, c)``: its rotation is
``exp(omega) · R0`` (a left-multiplied so(3) increment on the round's starting rotation ``R0``,
rad) and ``c`` its centre in the map (m), so ``x_cam = R (p - c)``; a rotation then leaves the
centre in place, which conditions the problem far better than ``(r, t)``. Points are map-frame
positions (m). The Jacobians by ``omega`` carry the left Jacobian of SO(3), so they are exact
away from the starting point too.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.sparse import csr_matrix

from robotstack.errors import InputError
from robotstack.geometry import wrap_angles
from robotstack.localizers.visual.geometry3d import rotvecs_to_matrices
from robotstack.localizers.visual.loop_closing import relative, relative_jacobians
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
    return _pixels(cam, calibration)


def _pixels(
    cam: NDArray[np.float64], calibration: StereoCalibration
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``(uv_px (N,2), right_x_px (N,), depth_m (N,))`` of camera-frame points (N, 3)."""
    depth = cam[:, 2]
    z = np.maximum(depth, MIN_DEPTH_M)
    u = calibration.fx * cam[:, 0] / z + calibration.cx
    v = calibration.fy * cam[:, 1] / z + calibration.cy
    right = u - calibration.fx * calibration.baseline_m / z
    return np.stack([u, v], axis=1), right, depth


def _pixel_jacobians(
    cam: NDArray[np.float64], calibration: StereoCalibration
) -> NDArray[np.float64]:
    """(N, 3, 3) derivatives of (u, v, u_r) of :func:`_pixels` by the camera-frame point (the
    depth clamped at :data:`MIN_DEPTH_M` has no derivative)."""
    fx, fy, b = calibration.fx, calibration.fy, calibration.baseline_m
    in_front = cam[:, 2] > MIN_DEPTH_M
    iz = 1.0 / np.maximum(cam[:, 2], MIN_DEPTH_M)
    iz2 = np.where(in_front, iz * iz, 0.0)
    D = np.zeros((len(cam), 3, 3))
    D[:, 0, 0] = D[:, 2, 0] = fx * iz
    D[:, 1, 1] = fy * iz
    D[:, 0, 2] = -fx * cam[:, 0] * iz2
    D[:, 1, 2] = -fy * cam[:, 1] * iz2
    D[:, 2, 2] = D[:, 0, 2] + fx * b * iz2
    return D


def skew(vectors: NDArray[np.float64]) -> NDArray[np.float64]:
    """(N, 3, 3) cross-product matrices ``[v]x`` of (N, 3) vectors."""
    S = np.zeros((len(vectors), 3, 3))
    S[:, 0, 1], S[:, 0, 2] = -vectors[:, 2], vectors[:, 1]
    S[:, 1, 0], S[:, 1, 2] = vectors[:, 2], -vectors[:, 0]
    S[:, 2, 0], S[:, 2, 1] = -vectors[:, 1], vectors[:, 0]
    return S


def left_jacobians(rotvecs: NDArray[np.float64]) -> NDArray[np.float64]:
    """(N, 3, 3) left Jacobians of SO(3) at (N, 3) rotation vectors (rad):
    ``exp(w + e) = exp(J_l(w) e) exp(w)`` to first order in ``e``."""
    theta = np.linalg.norm(rotvecs, axis=1)
    small = theta < 1e-6
    t = np.where(small, 1.0, theta)
    a = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(t)) / t**2)
    b = np.where(small, 1.0 / 6.0 - theta**2 / 120.0, (t - np.sin(t)) / t**3)
    W = skew(rotvecs)
    return np.asarray(np.eye(3) + a[:, None, None] * W + b[:, None, None] * (W @ W))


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
    robust costs before and after, and the solver's residual evaluation count."""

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
    """Jointly refine the free camera poses and free points (robust, sparse; local BA).

    ``T_cam_map`` (K, 4, 4) map → camera poses; ``points`` (P, 3) map-frame positions (m);
    ``fixed_cameras`` (K,) poses held constant (at least one is needed to fix the gauge unless
    every point is fixed); ``fixed_points`` (P,) points held constant (default: none);
    ``max_evaluations``: residual evaluations in all (Jacobian evaluations not counted);
    ``robust_rounds``: Huber reweighting rounds; ``factors``: floor and odometry priors on the
    cameras' base_link poses (:class:`PoseFactors`; plain least squares, not reweighted). Costs
    are the Huber cost of the scale-weighted errors plus the priors' squared residuals, before
    and after. The whole-map BA is :func:`.full_bundle.full_bundle_adjust` (gtsam).
    """
    T_cam_map = np.asarray(T_cam_map, dtype=np.float64)
    points = np.asarray(points, dtype=np.float64)
    n_cam, n_pt = len(T_cam_map), len(points)
    fixed_points = np.zeros(n_pt, dtype=bool) if fixed_points is None else fixed_points
    check_problem(n_cam, n_pt, obs, fixed_cameras, fixed_points)
    layout = _layout(fixed_cameras, fixed_points)
    if layout.n_params == 0 or (len(obs) == 0 and factors is None):
        return BundleResult(T_cam_map.copy(), points.copy(), 0.0, 0.0, 0)

    problem = _Problem(
        obs,
        calibration=calibration,
        scale_factor=scale_factor,
        factors=factors,
        fixed_cameras=fixed_cameras,
        layout=layout,
    )
    state = _State.of(T_cam_map, points)
    initial, row_weight = problem.huber(state)
    final, n_eval = initial, 0
    for _ in range(robust_rounds):
        budget = max_evaluations - n_eval
        if budget <= 0:
            break
        start = state
        result = least_squares(
            lambda x, s=start, w=row_weight: problem.residuals(s.moved(x, layout)) * w,
            start.params(layout),
            jac=lambda x, s=start, w=row_weight: problem.jacobian(s, x, w),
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
        state = start.moved(result.x, layout)
        final, row_weight = problem.huber(state)
    out = np.tile(np.eye(4), (n_cam, 1, 1))
    out[:, :3, :3] = state.rot
    out[:, :3, 3] = -np.einsum("nij,nj->ni", state.rot, state.centre)
    out[fixed_cameras] = T_cam_map[fixed_cameras]  # as given, not through their centres
    return BundleResult(out, state.points, initial, final, n_eval)


def check_problem(
    n_cameras: int,
    n_points: int,
    obs: Observations,
    fixed_cameras: NDArray[np.bool_],
    fixed_points: NDArray[np.bool_],
) -> None:
    """Refuse (:class:`InputError`) masks of the wrong length, a free gauge (no fixed camera
    while some point is free) and observations of cameras or points that do not exist."""
    if len(fixed_cameras) != n_cameras or len(fixed_points) != n_points:
        raise InputError("fixed masks do not match the number of cameras / points")
    if not np.any(fixed_cameras) and not np.all(fixed_points):
        raise InputError("fix at least one camera: the gauge is free", field="fixed_cameras")
    if len(obs) and (obs.camera.max() >= n_cameras or obs.point.max() >= n_points):
        raise InputError("observation indexes a camera or point that does not exist")


def bundle_cost(
    T_cam_map: NDArray[np.float64],
    points: NDArray[np.float64],
    obs: Observations,
    *,
    calibration: StereoCalibration,
    scale_factor: float,
    fixed_cameras: NDArray[np.bool_],
    factors: PoseFactors | None = None,
) -> float:
    """The cost that :func:`bundle_adjust` minimises, at the given poses and points: Huber cost
    of the scale-weighted reprojection errors plus the squared prior residuals (floor on the
    free cameras, odometry factors touching a free camera)."""
    T_cam_map = np.asarray(T_cam_map, dtype=np.float64)
    layout = _layout(fixed_cameras, np.zeros(len(points), dtype=bool))
    problem = _Problem(
        obs,
        calibration=calibration,
        scale_factor=scale_factor,
        factors=factors,
        fixed_cameras=fixed_cameras,
        layout=layout,
    )
    return problem.huber(_State.of(T_cam_map, np.asarray(points, dtype=np.float64)))[0]


@dataclass(frozen=True)
class _Layout:
    """Parameter columns of the free cameras (6 each: omega, centre) and points (3 each);
    -1 for fixed ones."""

    cam_col: NDArray[np.int64]
    pt_col: NDArray[np.int64]
    n_params: int


def _layout(fixed_cameras: NDArray[np.bool_], fixed_points: NDArray[np.bool_]) -> _Layout:
    free_cam = np.flatnonzero(~fixed_cameras)
    free_pt = np.flatnonzero(~fixed_points)
    cam_col = np.full(len(fixed_cameras), -1, dtype=np.int64)
    cam_col[free_cam] = np.arange(len(free_cam)) * 6
    pt_col = np.full(len(fixed_points), -1, dtype=np.int64)
    pt_col[free_pt] = len(free_cam) * 6 + np.arange(len(free_pt)) * 3
    return _Layout(cam_col, pt_col, len(free_cam) * 6 + len(free_pt) * 3)


@dataclass(frozen=True)
class _State:
    """Camera rotations ``R_cam_map`` (K,3,3) and centres (K,3, map frame, m), points (P,3)."""

    rot: NDArray[np.float64]
    centre: NDArray[np.float64]
    points: NDArray[np.float64]
    omega: NDArray[np.float64] | None = None  # (K, 3) increments that gave ``rot``, if any

    @staticmethod
    def of(T_cam_map: NDArray[np.float64], points: NDArray[np.float64]) -> _State:
        """The state of poses ``T_cam_map`` (K, 4, 4) and points (P, 3)."""
        rot = T_cam_map[:, :3, :3].copy()
        return _State(rot, -np.einsum("nji,nj->ni", rot, T_cam_map[:, :3, 3]), points.copy())

    def params(self, layout: _Layout) -> NDArray[np.float64]:
        """Parameter vector at this state (zero rotation increments)."""
        x = np.zeros(layout.n_params)
        cams = layout.cam_col >= 0
        cols = layout.cam_col[cams]
        for k in range(3):
            x[cols + 3 + k] = self.centre[cams, k]
        pts = layout.pt_col >= 0
        for k in range(3):
            x[layout.pt_col[pts] + k] = self.points[pts, k]
        return x

    def moved(self, x: NDArray[np.float64], layout: _Layout) -> _State:
        """The state of parameter vector ``x`` (increments relative to this state)."""
        rot, centre, pts = self.rot.copy(), self.centre.copy(), self.points.copy()
        omega = np.zeros((len(rot), 3))
        cams = np.flatnonzero(layout.cam_col >= 0)
        if len(cams):
            block = x[layout.cam_col[cams][:, None] + np.arange(6)]
            omega[cams] = block[:, :3]
            rot[cams] = rotvecs_to_matrices(block[:, :3]) @ self.rot[cams]
            centre[cams] = block[:, 3:]
        free = np.flatnonzero(layout.pt_col >= 0)
        if len(free):
            pts[free] = x[layout.pt_col[free][:, None] + np.arange(3)]
        return _State(rot, centre, pts, omega)


class _Problem:
    """Residuals (rows: u, v of every observation, u_r of the stereo ones, then the priors),
    their analytic Jacobian and the Huber weights of one bundle adjustment."""

    def __init__(
        self,
        obs: Observations,
        *,
        calibration: StereoCalibration,
        scale_factor: float,
        factors: PoseFactors | None,
        fixed_cameras: NDArray[np.bool_],
        layout: _Layout,
    ) -> None:
        self.obs = obs
        self.calibration = calibration
        self.layout = layout
        self.factors = factors
        self.stereo = np.flatnonzero(np.isfinite(obs.right_x_px))
        self.weight = scale_factor ** (-obs.octave.astype(np.float64))
        n_obs = len(obs)
        self.n_reproj = 2 * n_obs + len(self.stereo)
        # residual row -> observation, and each observation's rows for u, v, u_r (-1: mono)
        self.row_obs = np.concatenate([np.repeat(np.arange(n_obs), 2), self.stereo])
        self.obs_rows = np.column_stack(
            [2 * np.arange(n_obs), 2 * np.arange(n_obs) + 1, np.full(n_obs, -1)]
        )
        self.obs_rows[self.stereo, 2] = 2 * n_obs + np.arange(len(self.stereo))
        self.gate = np.where(np.isfinite(obs.right_x_px), CHI2_STEREO, CHI2_MONO)
        self.floor, self.odom = _prior_terms(factors, fixed_cameras)
        self.n_prior = 3 * len(self.floor) + 3 * len(self.odom)

    def residuals(self, s: _State) -> NDArray[np.float64]:
        obs = self.obs
        cam = np.einsum("nij,nj->ni", s.rot[obs.camera], s.points[obs.point] - s.centre[obs.camera])
        uv, right, _ = _pixels(cam, self.calibration)
        r_uv = (uv - obs.uv_px) * self.weight[:, None]
        st = self.stereo
        r_right = (right[st] - obs.right_x_px[st]) * self.weight[st]
        return np.concatenate([r_uv.ravel(), r_right, self._prior_residuals(s)])

    def jacobian(
        self, start: _State, x: NDArray[np.float64], row_weight: NDArray[np.float64]
    ) -> csr_matrix:
        """Sparse Jacobian of :meth:`residuals` times ``row_weight`` by the parameters ``x``
        (relative to ``start``)."""
        s = start.moved(x, self.layout)
        assert s.omega is not None
        obs = self.obs
        rot = s.rot[obs.camera]
        cam = np.einsum("nij,nj->ni", rot, s.points[obs.point] - s.centre[obs.camera])
        D = _pixel_jacobians(cam, self.calibration) * self.weight[:, None, None]
        Jl = left_jacobians(s.omega)[obs.camera]
        J_omega = -D @ skew(cam) @ Jl
        J_point = D @ rot
        rows: list[NDArray[np.int64]] = []
        cols: list[NDArray[np.int64]] = []
        vals: list[NDArray[np.float64]] = []
        for c in range(3):  # residual component u, v, u_r
            r = self.obs_rows[:, c]
            has = r >= 0
            cam_c = self.layout.cam_col[obs.camera]
            pt_c = self.layout.pt_col[obs.point]
            on_cam, on_pt = has & (cam_c >= 0), has & (pt_c >= 0)
            for k in range(3):
                rows += [r[on_cam], r[on_cam], r[on_pt]]
                cols += [cam_c[on_cam] + k, cam_c[on_cam] + 3 + k, pt_c[on_pt] + k]
                vals += [J_omega[on_cam, c, k], -J_point[on_cam, c, k], J_point[on_pt, c, k]]
        self._prior_jacobian(s, rows, cols, vals)
        row = np.concatenate(rows)
        return csr_matrix(
            (np.concatenate(vals) * row_weight[row], (row, np.concatenate(cols))),
            shape=(self.n_reproj + self.n_prior, self.layout.n_params),
        )

    def huber(self, s: _State) -> tuple[float, NDArray[np.float64]]:
        """Robust cost of ``s`` and the per-row weights (square roots of the Huber weights of
        each observation; 1 for prior rows)."""
        r = self.residuals(s)
        chi2 = np.bincount(self.row_obs, weights=r[: self.n_reproj] ** 2, minlength=len(self.obs))
        norm = np.sqrt(chi2)
        delta = np.sqrt(self.gate)
        cost = float(np.sum(np.where(norm <= delta, chi2, 2.0 * delta * norm - self.gate)))
        cost += float(np.sum(r[self.n_reproj :] ** 2))
        w = np.where(norm <= delta, 1.0, np.sqrt(delta / np.maximum(norm, 1e-12)))
        return cost, np.concatenate([w[self.row_obs], np.ones(self.n_prior)])

    def _prior_residuals(self, s: _State) -> NDArray[np.float64]:
        """Weighted floor (z, tilt x, tilt y per camera) and odometry (3 per factor) residuals."""
        f = self.factors
        if f is None or self.n_prior == 0:
            return np.zeros(0)
        R, p = base_poses_of_centres(f.T_base_cam, s.rot, s.centre)
        out = []
        if len(self.floor):
            assert f.floor_sigma_m is not None
            fl = self.floor
            out.append(
                np.column_stack(
                    [
                        (p[fl, 2] - f.floor_z_m) / f.floor_sigma_m,
                        R[fl, 0, 2] / f.tilt_sigma_rad,
                        R[fl, 1, 2] / f.tilt_sigma_rad,
                    ]
                ).ravel()
            )
        if len(self.odom):
            rows = self.odom
            motion = planar_motion(R, p, f.odom_first[rows], f.odom_second[rows])
            diff = motion - f.odom_motion[rows]
            diff[:, 2] = wrap_angles(diff[:, 2])
            out.append((diff / f.odom_sigma[rows]).ravel())
        return np.concatenate(out)

    def _prior_jacobian(
        self,
        s: _State,
        rows: list[NDArray[np.int64]],
        cols: list[NDArray[np.int64]],
        vals: list[NDArray[np.float64]],
    ) -> None:
        """Append the prior rows' Jacobian entries (by the cameras' omega and centre)."""
        f = self.factors
        if f is None or self.n_prior == 0:
            return
        assert s.omega is not None
        T_cam_base = np.linalg.inv(f.T_base_cam)
        R_map_cam = np.transpose(s.rot, (0, 2, 1))
        Jl = left_jacobians(s.omega)
        # d(R_map_cam a)/d(omega) = R_map_cam [a]x J_l
        d_pos = R_map_cam @ skew(np.tile(T_cam_base[:3, 3], (len(s.rot), 1))) @ Jl
        R, p = base_poses_of_centres(f.T_base_cam, s.rot, s.centre)
        row0 = self.n_reproj

        def add(row: NDArray[np.int64], cam: NDArray[np.int64], J: NDArray[np.float64]) -> None:
            col = self.layout.cam_col[cam]
            free = col >= 0
            for k in range(6):
                rows.append(row[free])
                cols.append(col[free] + k)
                vals.append(J[free, k])

        if len(self.floor):
            assert f.floor_sigma_m is not None
            fl = self.floor
            d_z = R_map_cam[fl] @ skew(np.tile(T_cam_base[:3, 2], (len(fl), 1))) @ Jl[fl]
            base = row0 + 3 * np.arange(len(fl))
            J = np.zeros((len(fl), 3, 6))
            J[:, 0, :3] = d_pos[fl, 2] / f.floor_sigma_m
            J[:, 0, 5] = 1.0 / f.floor_sigma_m
            J[:, 1, :3] = d_z[:, 0] / f.tilt_sigma_rad
            J[:, 2, :3] = d_z[:, 1] / f.tilt_sigma_rad
            for c in range(3):
                add(base + c, fl, J[:, c])
            row0 += 3 * len(fl)
        if len(self.odom):
            planar = np.zeros((len(s.rot), 3, 6))  # d(x, y, yaw)/d(omega, c) per camera
            planar[:, :2, :3] = d_pos[:, :2]
            planar[:, 0, 3] = planar[:, 1, 4] = 1.0
            d_x = R_map_cam @ skew(np.tile(T_cam_base[:3, 0], (len(s.rot), 1))) @ Jl
            b0, b1 = R[:, 0, 0], R[:, 1, 0]
            planar[:, 2, :3] = (b0[:, None] * d_x[:, 1] - b1[:, None] * d_x[:, 0]) / np.maximum(
                b0**2 + b1**2, 1e-12
            )[:, None]
            poses = np.column_stack([p[:, 0], p[:, 1], np.arctan2(b1, b0)])
            first, second = f.odom_first[self.odom], f.odom_second[self.odom]
            Ja, Jb = relative_jacobians(poses, first, second)
            sigma = f.odom_sigma[self.odom][:, :, None]
            base = row0 + 3 * np.arange(len(self.odom))
            for cams, Jm in ((first, Ja), (second, Jb)):
                J = (Jm @ planar[cams]) / sigma
                for c in range(3):
                    add(base + c, cams, J[:, c])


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


def base_poses_of_centres(
    T_base_cam: NDArray[np.float64], rot: NDArray[np.float64], centre: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """base_link poses ``(R_map_base (K,3,3), p_map_base (K,3))`` of cameras given by their
    ``T_cam_map`` rotations (K,3,3) and centres in the map (K,3, m)."""
    T_cam_base = np.linalg.inv(T_base_cam)
    R_map_cam = np.transpose(rot, (0, 2, 1))
    position = np.einsum("nij,j->ni", R_map_cam, T_cam_base[:3, 3]) + centre
    return R_map_cam @ T_cam_base[:3, :3], position


def base_poses(
    T_base_cam: NDArray[np.float64], rot: NDArray[np.float64], trans: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """base_link poses ``(R_map_base (K,3,3), p_map_base (K,3))`` of cameras given by their
    ``T_cam_map`` rotations (K,3,3) and translations (K,3)."""
    centre = -np.einsum("nji,nj->ni", rot, trans)
    return base_poses_of_centres(T_base_cam, rot, centre)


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
