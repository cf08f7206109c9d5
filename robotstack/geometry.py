"""Planar rigid-body geometry: angle wrapping and SE(2) poses.

Axes follow ROS REP-103 (x forward, y left, yaw counter-clockwise); units are metres and radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from robotstack.errors import InputError


def wrap_angle(angle_rad: float) -> float:
    """Wrap an angle to the half-open interval (-pi, pi]."""
    if not math.isfinite(angle_rad):
        raise InputError(f"angle is not finite: {angle_rad!r}")
    wrapped = math.remainder(angle_rad, math.tau)
    return math.pi if wrapped == -math.pi else wrapped


def wrap_angles(angles_rad: NDArray[np.float64]) -> NDArray[np.float64]:
    """Vectorised :func:`wrap_angle` for an array of angles (rad)."""
    wrapped = np.remainder(angles_rad + math.pi, math.tau) - math.pi
    return np.where(wrapped <= -math.pi, math.pi, wrapped)


def yaw_to_quaternion(yaw_rad: float) -> tuple[float, float, float, float]:
    """Quaternion (qx, qy, qz, qw) of a rotation by ``yaw_rad`` about +z (closed form: one
    angle needs no rotation object; the array conversions below use scipy's)."""
    half = 0.5 * yaw_rad
    return (0.0, 0.0, math.sin(half), math.cos(half))


def quaternion_to_yaw(qx: float, qy: float, qz: float, qw: float) -> float:
    """Yaw (rad, about +z) of a quaternion; roll and pitch are dropped."""
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


@dataclass(frozen=True, slots=True)
class Pose2D:
    """A planar pose: position ``x``, ``y`` (m) and heading ``yaw`` (rad, wrapped to (-pi, pi]).

    ``a @ b`` composes (``b`` expressed in ``a``'s frame); all values must be finite.
    """

    x: float
    y: float
    yaw: float

    def __post_init__(self) -> None:
        for name in ("x", "y", "yaw"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise InputError(f"pose has a non-finite value: {value!r}", field=name)
        object.__setattr__(self, "x", float(self.x))
        object.__setattr__(self, "y", float(self.y))
        object.__setattr__(self, "yaw", wrap_angle(float(self.yaw)))

    @staticmethod
    def identity() -> Pose2D:
        """The pose at the origin with zero heading."""
        return Pose2D(0.0, 0.0, 0.0)

    def compose(self, other: Pose2D) -> Pose2D:
        """This pose followed by ``other`` (``other`` expressed in this pose's frame)."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return Pose2D(
            self.x + c * other.x - s * other.y,
            self.y + s * other.x + c * other.y,
            self.yaw + other.yaw,
        )

    def __matmul__(self, other: Pose2D) -> Pose2D:
        return self.compose(other)

    def inverse(self) -> Pose2D:
        """The pose that undoes this one: ``p @ p.inverse()`` is the identity."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return Pose2D(-c * self.x - s * self.y, s * self.x - c * self.y, -self.yaw)

    def relative_to(self, base: Pose2D) -> Pose2D:
        """This pose expressed in the frame of ``base``: ``base.inverse() @ self``."""
        return base.inverse().compose(self)

    def transform_point(self, x: float, y: float) -> tuple[float, float]:
        """A point (m) given in this pose's frame, expressed in the parent frame."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return (self.x + c * x - s * y, self.y + s * x + c * y)

    def distance_to(self, other: Pose2D) -> float:
        """Planar Euclidean distance (m) between the two positions."""
        return math.hypot(self.x - other.x, self.y - other.y)

    def interpolate(self, other: Pose2D, fraction: float) -> Pose2D:
        """Pose a ``fraction`` (0 to 1) of the way to ``other``: linear in position,
        along the shorter arc in yaw."""
        if not 0.0 <= fraction <= 1.0:
            raise InputError(f"interpolation fraction {fraction!r} is outside [0, 1]")
        dyaw = wrap_angle(other.yaw - self.yaw)
        return Pose2D(
            self.x + fraction * (other.x - self.x),
            self.y + fraction * (other.y - self.y),
            self.yaw + fraction * dyaw,
        )

    def as_array(self) -> NDArray[np.float64]:
        """``[x, y, yaw]`` as a float array."""
        return np.array([self.x, self.y, self.yaw], dtype=np.float64)

    def as_matrix(self) -> NDArray[np.float64]:
        """The 3x3 homogeneous transform of this pose."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([[c, -s, self.x], [s, c, self.y], [0.0, 0.0, 1.0]])


def quaternions_to_matrices(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """(N, 3, 3) rotations of (N, 4) Hamilton quaternions ``(qx, qy, qz, qw)`` (normalized
    first; scipy's :class:`~scipy.spatial.transform.Rotation`). A zero quaternion is an
    :class:`InputError`."""
    try:
        rotations = Rotation.from_quat(np.asarray(q, dtype=np.float64).reshape(-1, 4))
    except ValueError as exc:
        raise InputError(f"not a rotation quaternion: {exc}") from exc
    return np.asarray(rotations.as_matrix(), dtype=np.float64)


def matrices_to_quaternions(r: NDArray[np.float64]) -> NDArray[np.float64]:
    """(N, 4) unit quaternions ``(qx, qy, qz, qw)`` with qw ≥ 0 (scipy's canonical sign) of
    (N, 3, 3) rotation matrices (scipy's :class:`~scipy.spatial.transform.Rotation`, which takes
    the nearest rotation of a matrix that is not exactly orthonormal)."""
    rotations = Rotation.from_matrix(np.asarray(r, dtype=np.float64).reshape(-1, 3, 3))
    return np.asarray(rotations.as_quat(canonical=True), dtype=np.float64)


def is_finite_pose(pose: object) -> bool:
    """``pose`` is a :class:`Pose2D` with finite x, y and yaw. :class:`Pose2D` checks this when
    it is built, but a plugin can get past that (``object.__setattr__``, ``__new__``): the pose
    layer's boundaries (localizer isolation, the selector) check again."""
    return isinstance(pose, Pose2D) and all(
        math.isfinite(value) for value in (pose.x, pose.y, pose.yaw)
    )
