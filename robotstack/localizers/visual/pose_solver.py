"""Motion-only pose refinement against fixed map points: fast Gauss-Newton, analytic Jacobian.

ORB-SLAM2's ``PoseOptimization``: residuals are the left-image reprojection error and, for
keypoints with a stereo match, the right-image x error, all divided by the keypoint's pyramid
scale (``scale_factor ** octave``); a Huber kernel per observation (threshold √χ², χ² = 5.991 mono,
7.815 stereo); a few rounds, each followed by the χ² gate, outliers of a round left out of the
next. The Jacobian is analytic (left-multiplied SE(3) increment), so one iteration is a handful
of vectorised numpy operations: this runs once or twice per frame and per map.

Frames: ``T_cam_map`` maps map points (m) into the left camera's optical frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from robotstack.drivers.zed2.frames import StereoCalibration
from robotstack.localizers.visual.geometry3d import rotvec_to_matrix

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


def _errors(
    T: NDArray[np.float64],
    xyz: NDArray[np.float64],
    uv_px: NDArray[np.float64],
    right_x_px: NDArray[np.float64],
    calib: StereoCalibration,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64]]:
    """Camera-frame points, inverse depth (0 behind the camera), in-front mask and (N, 3) pixel
    errors (u, v, u_right; 0 behind the camera)."""
    pc = xyz @ T[:3, :3].T + T[:3, 3]
    valid = pc[:, 2] > 1e-6
    inv_z = np.where(valid, 1.0 / np.where(valid, pc[:, 2], 1.0), 0.0)
    u = calib.fx * pc[:, 0] * inv_z + calib.cx
    v = calib.fy * pc[:, 1] * inv_z + calib.cy
    ur = u - calib.fx * calib.baseline_m * inv_z
    err = np.stack([u - uv_px[:, 0], v - uv_px[:, 1], ur - right_x_px], axis=1)
    err[~valid] = 0.0
    return pc, inv_z, valid, err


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
    ``right_x_px`` (N,) NaN where mono, ``octave`` (N,))."""
    calib = calibration
    stereo = np.isfinite(right_x_px)
    right = np.where(stereo, right_x_px, 0.0)
    inv_sigma = scale_factor ** (-np.asarray(octave, dtype=np.float64))
    threshold = np.where(stereo, CHI2_STEREO, CHI2_MONO)

    def chi2_of(pose: NDArray[np.float64]) -> NDArray[np.float64]:
        return _chi2(
            pose, xyz, uv_px=uv_px, right=right, stereo=stereo, inv_sigma=inv_sigma, calib=calib
        )

    use = np.ones(len(xyz), dtype=bool)
    T = np.asarray(T_cam_map, dtype=np.float64).copy()
    for _ in range(rounds):
        if np.count_nonzero(use) < 6:
            break
        p, uv, r, s, st, th = (
            xyz[use],
            uv_px[use],
            right[use],
            inv_sigma[use],
            stereo[use],
            (threshold[use]),
        )
        for _ in range(iterations):
            pc, iz, valid, err = _errors(T, p, uv, r, calib)
            err *= s[:, None]
            err[:, 2] *= st
            chi2 = np.sum(err * err, axis=1)
            norm = np.sqrt(chi2)
            k = np.sqrt(th)
            w = np.where(norm <= k, 1.0, k / np.maximum(norm, 1e-12)) * valid
            J = _jacobian(pc, iz, calib)
            J *= (s * np.sqrt(w))[:, None, None]
            J[:, 2, :] *= st[:, None]
            flat = J.reshape(-1, 6)
            ew = (err * np.sqrt(w)[:, None]).reshape(-1)
            H = flat.T @ flat
            g = flat.T @ ew
            try:
                delta = -np.linalg.solve(H + 1e-9 * np.eye(6), g)
            except np.linalg.LinAlgError:
                break
            step = np.eye(4)
            step[:3, :3] = rotvec_to_matrix(delta[:3])
            step[:3, 3] = delta[3:]
            T = step @ T
            if np.linalg.norm(delta) < 1e-5:
                break
        use = chi2_of(T) < threshold
    chi2 = chi2_of(T)
    inliers = chi2 < threshold
    pc, iz, _, _ = _errors(T, xyz[inliers], uv_px[inliers], right[inliers], calib)
    J = _jacobian(pc, iz, calib) * inv_sigma[inliers, None, None]
    J[:, 2, :] *= stereo[inliers, None]
    flat = J.reshape(-1, 6)
    return PoseFit(T, inliers, chi2, np.where(stereo, 3, 2), flat.T @ flat)


def _jacobian(
    pc: NDArray[np.float64], iz: NDArray[np.float64], calib: StereoCalibration
) -> NDArray[np.float64]:
    """(N, 3, 6) derivatives of (u, v, u_right) by the left SE(3) increment (omega, v)."""
    fx, fy, b = calib.fx, calib.fy, calib.baseline_m
    x, y, zc = pc[:, 0], pc[:, 1], pc[:, 2]
    # d(u, v, ur)/d(pc) = [a 0 c], [0 e f], [a 0 cr]; d(pc)/d(omega, v) = [-[pc]x | I]
    a, e = fx * iz, fy * iz
    c, f = -fx * x * iz * iz, -fy * y * iz * iz
    cr = -fx * (x - b) * iz * iz
    J = np.zeros((len(x), 3, 6))
    J[:, 0, 0], J[:, 0, 1], J[:, 0, 2] = c * y, a * zc - c * x, -a * y
    J[:, 0, 3], J[:, 0, 5] = a, c
    J[:, 1, 0], J[:, 1, 1], J[:, 1, 2] = f * y - e * zc, -f * x, e * x
    J[:, 1, 4], J[:, 1, 5] = e, f
    J[:, 2, 0], J[:, 2, 1], J[:, 2, 2] = cr * y, a * zc - cr * x, -a * y
    J[:, 2, 3], J[:, 2, 5] = a, cr
    return J


def _chi2(
    T: NDArray[np.float64],
    xyz: NDArray[np.float64],
    *,
    uv_px: NDArray[np.float64],
    right: NDArray[np.float64],
    stereo: NDArray[np.bool_],
    inv_sigma: NDArray[np.float64],
    calib: StereoCalibration,
) -> NDArray[np.float64]:
    """Scale-normalised squared error of every correspondence (``inf`` behind the camera)."""
    _, _, valid, err = _errors(T, xyz, uv_px, right, calib)
    err[:, 2] *= stereo
    chi2: NDArray[np.float64] = np.sum((err * inv_sigma[:, None]) ** 2, axis=1)
    chi2[~valid] = np.inf
    return chi2
