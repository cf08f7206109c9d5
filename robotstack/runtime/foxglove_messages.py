"""Foxglove SDK messages built from the stack's types: stamps, poses, transforms, the scene.

Stamps given here are already in the recording's time base (ns since the Unix epoch, see
:class:`~robotstack.runtime.recorder.McapRecorder`).
"""

from __future__ import annotations

import numpy as np
from foxglove.messages import (
    Color,
    FrameTransform,
    LinePrimitive,
    LinePrimitiveLineType,
    PackedElementField,
    PackedElementFieldNumericType,
    Point3,
    PointCloud,
    Pose,
    PosesInFrame,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    Timestamp,
    Vector3,
)
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from robotstack.geometry import Pose2D, yaw_to_quaternion

BASE_FRAME = "base_link"
CAMERA_FRAME = "camera_left_optical"
ODOM_FRAME = "odom"

_ROUTE_COLOR = Color(r=0.1, g=0.8, b=0.2, a=1.0)


def timestamp(stamp_ns: int) -> Timestamp:
    """A Foxglove timestamp of ``stamp_ns`` (ns since the epoch)."""
    return Timestamp(sec=stamp_ns // 1_000_000_000, nsec=stamp_ns % 1_000_000_000)


def _planar(p: Pose2D) -> tuple[Vector3, Quaternion]:
    qx, qy, qz, qw = yaw_to_quaternion(p.yaw)
    return Vector3(x=p.x, y=p.y, z=0.0), Quaternion(x=qx, y=qy, z=qz, w=qw)


def _spatial(T: NDArray[np.float64]) -> tuple[Vector3, Quaternion]:
    qx, qy, qz, qw = (float(v) for v in Rotation.from_matrix(T[:3, :3]).as_quat())
    x, y, z = (float(v) for v in T[:3, 3])
    return Vector3(x=x, y=y, z=z), Quaternion(x=qx, y=qy, z=qz, w=qw)


def pose2d(p: Pose2D) -> Pose:
    """A planar pose (m, rad) as a 3-D pose at z = 0."""
    position, orientation = _planar(p)
    return Pose(position=position, orientation=orientation)


def pose_matrix(T: NDArray[np.float64]) -> Pose:
    """A 4x4 homogeneous transform (m) as a pose."""
    position, orientation = _spatial(T)
    return Pose(position=position, orientation=orientation)


def _frame_transform(
    stamp_ns: int, parent: str, child: str, parts: tuple[Vector3, Quaternion]
) -> FrameTransform:
    return FrameTransform(
        timestamp=timestamp(stamp_ns),
        parent_frame_id=parent,
        child_frame_id=child,
        translation=parts[0],
        rotation=parts[1],
    )


def transform2d(stamp_ns: int, parent: str, child: str, p: Pose2D) -> FrameTransform:
    """``parent`` ← ``child`` as the planar pose ``p`` of the child in the parent."""
    return _frame_transform(stamp_ns, parent, child, _planar(p))


def transform_matrix(
    stamp_ns: int, parent: str, child: str, T: NDArray[np.float64]
) -> FrameTransform:
    """``parent`` ← ``child`` as the 4x4 transform ``T``."""
    return _frame_transform(stamp_ns, parent, child, _spatial(T))


def route_scene(stamp_ns: int, frame: str, line: NDArray[np.float64]) -> SceneUpdate:
    """The reference line ((N, 2) or (N, 3) m in ``frame``) as one line-strip entity
    ``reference_line``."""
    points = [
        Point3(x=float(p[0]), y=float(p[1]), z=float(p[2]) if len(p) > 2 else 0.0) for p in line
    ]
    entity = SceneEntity(
        timestamp=timestamp(stamp_ns),
        frame_id=frame,
        id="reference_line",
        lines=[
            LinePrimitive(
                type=LinePrimitiveLineType.LineStrip,
                thickness=0.05,
                points=points,
                color=_ROUTE_COLOR,
            )
        ],
    )
    return SceneUpdate(entities=[entity])


def keyframe_poses(stamp_ns: int, frame: str, keyframes: NDArray[np.float64]) -> PosesInFrame:
    """Keyframe poses ((K, 4, 4), camera → ``frame``) as a pose array."""
    return PosesInFrame(
        timestamp=timestamp(stamp_ns),
        frame_id=frame,
        poses=[pose_matrix(T) for T in keyframes],
    )


_XYZ_FIELDS = [
    PackedElementField(name=name, offset=4 * i, type=PackedElementFieldNumericType.Float32)
    for i, name in enumerate("xyz")
]


def point_cloud(stamp_ns: int, frame: str, points: NDArray[np.float64]) -> PointCloud:
    """Map points ((P, 3) m in ``frame``) as a float32 x, y, z point cloud."""
    data = np.ascontiguousarray(points, dtype="<f4").tobytes()
    return PointCloud(
        timestamp=timestamp(stamp_ns),
        frame_id=frame,
        pose=pose_matrix(np.eye(4)),
        point_stride=12,
        fields=_XYZ_FIELDS,
        data=data,
    )
