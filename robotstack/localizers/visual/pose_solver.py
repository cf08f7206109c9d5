"""Motion-only pose refinement against fixed map points: fast Gauss-Newton, analytic Jacobian.

ORB-SLAM2's ``PoseOptimization``: residuals are the left-image reprojection error and, for
keypoints with a stereo match, the right-image x error, all divided by the keypoint's pyramid
scale (``scale_factor ** octave``); a Huber kernel per observation (threshold √χ², χ² = 5.991 mono,
7.815 stereo); a few rounds, each followed by the χ² gate, outliers of a round left out of the
next. The Jacobian is analytic (left-multiplied SE(3) increment), so one iteration is a handful
of vectorised numpy operations: this runs once or twice per frame and per map.

:func:`pnp_ransac` is the one PnP RANSAC of tracking and relocalization (OpenCV's
``solvePnPRansac``, seeded).

Frames: ``T_cam_map`` maps map points (m) into the left camera's optical frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from robotstack.localizers.visual.geometry3d import matrix_to_rotvec, rotvec_to_matrix
from robotstack.stereo import StereoCalibration

CHI2_MONO = 5.991
CHI2_STEREO = 7.815


@dataclass(frozen=True)
class PoseFit:
    """A refined ``T_cam_map`` (4x4), the inlier mask over the correspondences, each one's
    scale-normalised squared error (``inf`` behind the camera), its number of residual
    components (2 mono, 3 stereo), and the Gauss-Newton information matrix of the inliers
    (6x6, for the left increment ``(omega, v)``; its inverse is the pose covariance for a
    keypoint noise of 1 px × the octave's scale)."""

    T_cam_map: NDArray[np.float64]
    inliers: NDArray[np.bool_]
    chi2: NDArray[np.float64]
    components: NDArray[np.int64]
    information: NDArray[np.float64]


def pnp_ransac(
    xyz_map: NDArray[np.float64],
    uv_px: NDArray[np.float32] | NDArray[np.float64],
    K: NDArray[np.float64],
    *,
    iterations: int,
    reprojection_px: float,
    min_inliers: int,
    guess: NDArray[np.float64] | None = None,
    p3p: bool = False,
) -> tuple[NDArray[np.float64], NDArray[np.intp]] | None:
    """``T_cam_map`` (4x4) of PnP with RANSAC on map points (N, 3, m) and their pixels (N, 2),
    and the RANSAC inliers (indices into the N): EPnP minimal sets of 5, or with ``p3p`` P3P
    minimal sets of 4 (EPnP on the inliers at the end), or from ``guess`` (a ``T_cam_map``)
    the iterative solver; ``None`` when it fails or keeps fewer than ``min_inliers`` inliers
    (``reprojection_px`` gate).

    P3P costs about a third of EPnP per iteration, and at an inlier ratio ``w`` a draw of 4 is
    all inliers with probability ``w**4`` against ``w**5``: at the same iteration limit it
    finds a weak candidate's pose more often and stops sooner on a good one.

    RANSAC draws from the thread's OpenCV RNG, which is seeded here: a frame's pose does not
    depend on what ran before in the thread (other maps, earlier runs, test order)."""
    if guess is None:
        rvec, tvec = np.zeros((3, 1)), np.zeros((3, 1))
        flags = cv2.SOLVEPNP_P3P if p3p else cv2.SOLVEPNP_EPNP
    else:
        rvec = matrix_to_rotvec(guess[:3, :3]).reshape(3, 1)
        tvec = guess[:3, 3].reshape(3, 1).copy()
        flags = cv2.SOLVEPNP_ITERATIVE
    cv2.setRNGSeed(0)
    ok, rvec_out, tvec_out, inliers = cv2.solvePnPRansac(
        np.asarray(xyz_map, dtype=np.float64),
        np.asarray(uv_px, dtype=np.float64),
        K,
        None,
        rvec=rvec,
        tvec=tvec,
        useExtrinsicGuess=guess is not None,
        iterationsCount=iterations,
        reprojectionError=reprojection_px,
        confidence=0.999,
        flags=flags,
    )
    if not ok or inliers is None or len(inliers) < min_inliers:
        return None
    T = np.eye(4)
    T[:3, :3] = rotvec_to_matrix(np.asarray(rvec_out, dtype=np.float64).reshape(3))
    T[:3, 3] = np.asarray(tvec_out, dtype=np.float64).reshape(3)
    if not np.all(np.isfinite(T)):
        return None
    return T, np.asarray(inliers, dtype=np.intp).ravel()


def _residuals(
    T: NDArray[np.float64],
    xyz: NDArray[np.float64],
    *,
    observed: NDArray[np.float64],
    stereo: NDArray[np.float64],
    inv_sigma: NDArray[np.float64],
    calib: StereoCalibration,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64]]:
    """Camera-frame points, inverse depth (0 behind the camera), in-front mask and (N, 3)
    scale-normalised pixel errors (u, v, u_right; u_right 0 where ``stereo`` is 0, all 0
    behind the camera). ``observed`` (N, 3) holds the keypoint's u, v and right-image x."""
    pc = xyz @ T[:3, :3].T + T[:3, 3]
    z = pc[:, 2]
    valid = z > 1e-6
    iz = np.divide(1.0, z, out=np.zeros_like(z), where=valid)
    err = np.empty_like(pc)
    err[:, 0] = calib.fx * pc[:, 0] * iz + calib.cx
    err[:, 1] = calib.fy * pc[:, 1] * iz + calib.cy
    err[:, 2] = err[:, 0] - calib.fx * calib.baseline_m * iz
    err -= observed
    err[:, 2] *= stereo
    err *= inv_sigma[:, None]
    err[~valid] = 0.0
    return pc, iz, valid, err


def refine_pose(
    T_cam_map: NDArray[np.float64],
    xyz: NDArray[np.float64],
    uv_px: NDArray[np.float64],
    right_x_px: NDArray[np.float64],
    octave: NDArray[np.int64] | NDArray[np.int8],
    *,
    calibration: StereoCalibration,
    scale_factor: float,
    rounds: int = 4,
    iterations: int = 6,
) -> PoseFit:
    """Refine ``T_cam_map`` from (N, 3) map points and their keypoints (``uv_px`` (N, 2),
    ``right_x_px`` (N,) NaN where mono, ``octave`` (N,)). A round whose χ² gate keeps the same
    inliers as the round before ends the refinement (the next round would repeat it)."""
    calib = calibration
    stereo_mask = np.isfinite(right_x_px)
    stereo = stereo_mask.astype(np.float64)
    observed = np.column_stack([uv_px, np.where(stereo_mask, right_x_px, 0.0)])
    inv_sigma = scale_factor ** (-np.asarray(octave, dtype=np.float64))
    threshold = np.where(stereo_mask, CHI2_STEREO, CHI2_MONO)

    def chi2_of(pose: NDArray[np.float64]) -> NDArray[np.float64]:
        _, _, valid, err = _residuals(
            pose, xyz, observed=observed, stereo=stereo, inv_sigma=inv_sigma, calib=calib
        )
        chi2: NDArray[np.float64] = np.einsum("ij,ij->i", err, err)
        chi2[~valid] = np.inf
        return chi2

    use = np.ones(len(xyz), dtype=bool)
    T = np.asarray(T_cam_map, dtype=np.float64).copy()
    for _ in range(rounds):
        if np.count_nonzero(use) < 6:
            break
        p, obs, s, st = xyz[use], observed[use], inv_sigma[use], stereo[use]
        kernel = np.sqrt(threshold[use])
        for _ in range(iterations):
            pc, iz, valid, err = _residuals(T, p, observed=obs, stereo=st, inv_sigma=s, calib=calib)
            norm = np.sqrt(np.einsum("ij,ij->i", err, err))
            sqrt_w = np.sqrt(
                np.where(norm <= kernel, 1.0, kernel / np.maximum(norm, 1e-12)) * valid
            )
            J = _jacobian(pc, iz, calib)
            J *= (s * sqrt_w)[:, None, None]
            J[:, 2, :] *= st[:, None]
            flat = J.reshape(-1, 6)
            H = flat.T @ flat
            g = flat.T @ (err * sqrt_w[:, None]).reshape(-1)
            try:
                delta = -np.linalg.solve(H + 1e-9 * np.eye(6), g)
            except np.linalg.LinAlgError:
                break
            step = np.eye(4)
            step[:3, :3] = rotvec_to_matrix(delta[:3])
            step[:3, 3] = delta[3:]
            T = step @ T
            if float(delta @ delta) < 1e-10:
                break
        gated = chi2_of(T) < threshold
        if np.array_equal(gated, use):
            break
        use = gated
    chi2 = chi2_of(T)
    inliers = chi2 < threshold
    pc, iz, _, _ = _residuals(
        T,
        xyz[inliers],
        observed=observed[inliers],
        stereo=stereo[inliers],
        inv_sigma=inv_sigma[inliers],
        calib=calib,
    )
    J = _jacobian(pc, iz, calib) * inv_sigma[inliers, None, None]
    J[:, 2, :] *= stereo[inliers, None]
    flat = J.reshape(-1, 6)
    return PoseFit(T, inliers, chi2, np.where(stereo_mask, 3, 2), flat.T @ flat)


def _jacobian(
    pc: NDArray[np.float64], iz: NDArray[np.float64], calib: StereoCalibration
) -> NDArray[np.float64]:
    """(N, 3, 6) derivatives of (u, v, u_right) by the left SE(3) increment (omega, v)."""
    fx, fy, b = calib.fx, calib.fy, calib.baseline_m
    x, y, zc = pc[:, 0], pc[:, 1], pc[:, 2]
    # d(u, v, ur)/d(pc) = [a 0 c], [0 e f], [a 0 cr]; d(pc)/d(omega, v) = [-[pc]x | I]
    a, e = fx * iz, fy * iz
    iz2 = iz * iz
    c, f = -fx * x * iz2, -fy * y * iz2
    cr = c + fx * b * iz2
    J = np.zeros((len(x), 3, 6))
    J[:, 0, 0], J[:, 0, 1], J[:, 0, 2] = c * y, a * zc - c * x, -a * y
    J[:, 0, 3], J[:, 0, 5] = a, c
    J[:, 1, 0], J[:, 1, 1], J[:, 1, 2] = f * y - e * zc, -f * x, e * x
    J[:, 1, 4], J[:, 1, 5] = e, f
    J[:, 2, 0], J[:, 2, 1], J[:, 2, 2] = cr * y, a * zc - cr * x, J[:, 0, 2]
    J[:, 2, 3], J[:, 2, 5] = a, cr
    return J
