"""Small SE(3) helpers shared by the visual mapper, bundle adjustment and alignment.

Poses are 4x4 homogeneous matrices ``T_a_b`` mapping points in frame ``b`` to frame ``a``
(metres, radians). A 6-vector pose parameter is ``(rx, ry, rz, tx, ty, tz)``: a Rodrigues
rotation vector (rad) and a translation (m), as OpenCV's ``rvec``/``tvec`` use them.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from robotstack.errors import InputError

Matrix4 = NDArray[np.float64]


def make_pose(rotation: NDArray[np.float64], translation: NDArray[np.float64]) -> Matrix4:
    """4x4 pose from a 3x3 rotation and a 3-vector translation (m)."""
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = np.asarray(translation, dtype=np.float64).reshape(3)
    return pose


def invert_pose(pose: Matrix4) -> Matrix4:
    """Inverse of a rigid transform (exact, no general matrix inversion)."""
    rotation = pose[:3, :3]
    return make_pose(rotation.T, -rotation.T @ pose[:3, 3])


def rotvec_to_matrix(rotvec: NDArray[np.float64]) -> NDArray[np.float64]:
    """3x3 rotation of a Rodrigues vector (rad)."""
    matrix, _ = cv2.Rodrigues(np.asarray(rotvec, dtype=np.float64).reshape(3, 1))
    return np.asarray(matrix, dtype=np.float64)


def rotvecs_to_matrices(rotvecs: NDArray[np.float64]) -> NDArray[np.float64]:
    """(N, 3, 3) rotations of (N, 3) Rodrigues vectors (rad), vectorised."""
    rotvecs = np.asarray(rotvecs, dtype=np.float64).reshape(-1, 3)
    angle = np.linalg.norm(rotvecs, axis=1)
    small = angle < 1e-12
    axis = rotvecs / np.where(small, 1.0, angle)[:, None]
    kx, ky, kz = axis[:, 0], axis[:, 1], axis[:, 2]
    zero = np.zeros_like(kx)
    cross = np.stack(
        [np.stack([zero, -kz, ky], 1), np.stack([kz, zero, -kx], 1), np.stack([-ky, kx, zero], 1)],
        axis=1,
    )
    sin = np.sin(angle)[:, None, None]
    one_minus_cos = (1.0 - np.cos(angle))[:, None, None]
    rotations = np.eye(3) + sin * cross + one_minus_cos * (cross @ cross)
    rotations[small] = np.eye(3)
    return np.asarray(rotations, dtype=np.float64)


def matrix_to_rotvec(rotation: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rodrigues vector (rad) of a 3x3 rotation."""
    rotvec, _ = cv2.Rodrigues(np.asarray(rotation, dtype=np.float64))
    return np.asarray(rotvec, dtype=np.float64).reshape(3)


def pose_to_params(pose: Matrix4) -> NDArray[np.float64]:
    """``(rx, ry, rz, tx, ty, tz)`` of a 4x4 pose."""
    return np.concatenate([matrix_to_rotvec(pose[:3, :3]), pose[:3, 3]])


def params_to_pose(params: NDArray[np.float64]) -> Matrix4:
    """4x4 pose of ``(rx, ry, rz, tx, ty, tz)``."""
    return make_pose(rotvec_to_matrix(params[:3]), params[3:6])


def transform_points(pose: Matrix4, points: NDArray[np.float64]) -> NDArray[np.float64]:
    """Apply a 4x4 pose to (N, 3) points."""
    return np.asarray(points @ pose[:3, :3].T + pose[:3, 3], dtype=np.float64)


def rotation_angle(rotation: NDArray[np.float64]) -> float:
    """Angle (rad, in [0, pi]) of a 3x3 rotation."""
    cos_angle = (float(np.trace(rotation)) - 1.0) / 2.0
    return float(np.arccos(np.clip(cos_angle, -1.0, 1.0)))


def yaw_pose(x_m: float, y_m: float, yaw_rad: float, z_m: float = 0.0) -> Matrix4:
    """4x4 pose of a planar pose (rotation about +z)."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return make_pose(rotation, np.array([x_m, y_m, z_m]))


def check_pose(pose: NDArray[np.float64], *, source: str, field: str) -> Matrix4:
    """Validate a 4x4 rigid transform (finite, orthonormal rotation, last row 0 0 0 1)."""
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise InputError(
            f"expected a finite 4x4 transform, got shape {pose.shape}", source=source, field=field
        )
    rotation = pose[:3, :3]
    if (
        not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-6)
        or np.linalg.det(rotation) < 0
        or not np.allclose(pose[3], [0.0, 0.0, 0.0, 1.0])
    ):
        raise InputError(
            "not a rigid transform (rotation not orthonormal)", source=source, field=field
        )
    return pose
