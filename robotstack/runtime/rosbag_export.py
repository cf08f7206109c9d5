"""ROS 2 bag export of a run's TUM trajectories, with the pure-Python ``rosbags`` package
(optional extra; no ROS installation needed).

Topics (CDR, ROS 2 Humble message definitions; bag stamps = the TUM stamps in ns):

- ``/odom`` (``nav_msgs/msg/Odometry``, frame ``odom``, child ``base_link``): the wheel odometry,
  its twist (body frame, m/s and rad/s) from consecutive poses, covariances zero (unknown);
- ``/tf`` (``tf2_msgs/msg/TFMessage``): odom→base_link at every odometry pose and, when a
  selected trajectory is given, map→odom at each selected pose (the selected map→base_link
  composed with the inverse of the odometry interpolated at that stamp; planar, REP-105);
- ``/localizer/<name>/pose`` (``geometry_msgs/msg/PoseStamped``, frame ``map``): every pose
  trajectory as it is (3-D rows kept), the selected one as ``selected``.
"""

from __future__ import annotations

import bisect
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from robotstack.clock import NS_PER_S
from robotstack.errors import InputError, RobotstackError
from robotstack.estimate import ODOM_FRAME
from robotstack.geometry import Pose2D, yaw_to_quaternion
from robotstack.tum import Trajectory

BASE_FRAME = "base_link"
ODOM_TOPIC = "/odom"
TF_TOPIC = "/tf"


def _rosbags() -> tuple[Any, Any]:
    """The rosbags ``Writer`` and a ROS 2 Humble type store (a clear error when not installed)."""
    try:
        from rosbags.rosbag2 import Writer
        from rosbags.typesys import Stores, get_typestore
    except ImportError as exc:
        raise RobotstackError(
            "ROS 2 bag export needs the 'rosbags' package: pip install rosbags"
        ) from exc
    return Writer, get_typestore(Stores.ROS2_HUMBLE)


class _Messages:
    """Builders of the ROS messages the export writes."""

    def __init__(self, typestore: Any) -> None:
        self.store = typestore
        self.t = typestore.types

    def header(self, stamp_ns: int, frame: str) -> Any:
        stamp = self.t["builtin_interfaces/msg/Time"](
            sec=stamp_ns // NS_PER_S, nanosec=stamp_ns % NS_PER_S
        )
        return self.t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def pose(self, row: NDArray[np.float64]) -> Any:
        x, y, z, qx, qy, qz, qw = (float(v) for v in row)
        return self.t["geometry_msgs/msg/Pose"](
            position=self.t["geometry_msgs/msg/Point"](x=x, y=y, z=z),
            orientation=self.t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
        )

    def vector(self, x: float, y: float, z: float) -> Any:
        return self.t["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)

    def transform(self, stamp_ns: int, parent: str, child: str, row: NDArray[np.float64]) -> Any:
        x, y, z, qx, qy, qz, qw = (float(v) for v in row)
        return self.t["geometry_msgs/msg/TransformStamped"](
            header=self.header(stamp_ns, parent),
            child_frame_id=child,
            transform=self.t["geometry_msgs/msg/Transform"](
                translation=self.vector(x, y, z),
                rotation=self.t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
            ),
        )

    def odometry(
        self, stamp_ns: int, row: NDArray[np.float64], twist: tuple[float, float, float]
    ) -> Any:
        zeros = np.zeros(36, dtype=np.float64)
        return self.t["nav_msgs/msg/Odometry"](
            header=self.header(stamp_ns, ODOM_FRAME),
            child_frame_id=BASE_FRAME,
            pose=self.t["geometry_msgs/msg/PoseWithCovariance"](
                pose=self.pose(row), covariance=zeros
            ),
            twist=self.t["geometry_msgs/msg/TwistWithCovariance"](
                twist=self.t["geometry_msgs/msg/Twist"](
                    linear=self.vector(twist[0], twist[1], 0.0),
                    angular=self.vector(0.0, 0.0, twist[2]),
                ),
                covariance=zeros.copy(),
            ),
        )

    def pose_stamped(self, stamp_ns: int, frame: str, row: NDArray[np.float64]) -> Any:
        return self.t["geometry_msgs/msg/PoseStamped"](
            header=self.header(stamp_ns, frame), pose=self.pose(row)
        )

    def serialize(self, message: Any) -> bytes:
        return bytes(self.store.serialize_cdr(message, message.__msgtype__))


def _row(pose: Pose2D) -> NDArray[np.float64]:
    return np.array([pose.x, pose.y, 0.0, *yaw_to_quaternion(pose.yaw)])


def body_twist(previous: Pose2D, current: Pose2D, dt_s: float) -> tuple[float, float, float]:
    """Body-frame (vx m/s, vy m/s, omega rad/s) that moves ``previous`` to ``current`` in
    ``dt_s``; zero when ``dt_s`` is not positive."""
    if dt_s <= 0:
        return (0.0, 0.0, 0.0)
    delta = current.relative_to(previous)
    return (delta.x / dt_s, delta.y / dt_s, delta.yaw / dt_s)


def odom_at(odometry: Trajectory, poses: list[Pose2D], stamp_ns: int) -> Pose2D | None:
    """The odometry pose interpolated at ``stamp_ns``; ``None`` outside its span."""
    stamps = odometry.stamps_ns
    if len(stamps) == 0 or stamp_ns < stamps[0] or stamp_ns > stamps[-1]:
        return None
    i = bisect.bisect_left(stamps.tolist(), stamp_ns)
    if stamps[i] == stamp_ns:
        return poses[i]
    t0, t1 = int(stamps[i - 1]), int(stamps[i])
    return poses[i - 1].interpolate(poses[i], (stamp_ns - t0) / (t1 - t0))


def export_bag(
    out: str | Path,
    *,
    odometry: Trajectory | None = None,
    poses: Mapping[str, Trajectory] | None = None,
    selected: Trajectory | None = None,
    map_frame: str = "map",
) -> dict[str, int]:
    """Write a ROS 2 bag (folder ``out``, sqlite3 storage) with the topics of the module
    docstring; returns the message count per topic. ``out`` must not exist yet."""
    out = Path(out)
    if out.exists():
        raise InputError("already exists: give a new folder for the bag", source=str(out))
    poses = dict(poses or {})
    if selected is not None:
        if "selected" in poses:
            raise InputError("'selected' is given twice", field="selected")
        poses["selected"] = selected
    if odometry is None and not poses:
        raise InputError("nothing to export: give odometry or pose trajectories")
    writer_class, typestore = _rosbags()
    build = _Messages(typestore)
    counts: dict[str, int] = {}
    with writer_class(out, version=8) as writer:
        connections: dict[str, Any] = {}

        def write(topic: str, stamp_ns: int, message: Any) -> None:
            connection = connections.get(topic)
            if connection is None:
                connection = writer.add_connection(topic, message.__msgtype__, typestore=typestore)
                connections[topic] = connection
            writer.write(connection, stamp_ns, build.serialize(message))
            counts[topic] = counts.get(topic, 0) + 1

        odom_poses = odometry.poses2d() if odometry is not None else []
        if odometry is not None:
            previous: tuple[int, Pose2D] | None = None
            for stamp, row, pose in zip(
                odometry.stamps_ns.tolist(), odometry.rows, odom_poses, strict=True
            ):
                twist = (
                    (0.0, 0.0, 0.0)
                    if previous is None
                    else body_twist(previous[1], pose, (stamp - previous[0]) / NS_PER_S)
                )
                previous = (stamp, pose)
                write(ODOM_TOPIC, stamp, build.odometry(stamp, row, twist))
                transforms = [build.transform(stamp, ODOM_FRAME, BASE_FRAME, row)]
                write(TF_TOPIC, stamp, typestore.types["tf2_msgs/msg/TFMessage"](transforms))
        if selected is not None and odometry is not None:
            for stamp, map_pose in zip(
                selected.stamps_ns.tolist(), selected.poses2d(), strict=True
            ):
                odom_pose = odom_at(odometry, odom_poses, stamp)
                if odom_pose is None:
                    continue
                map_to_odom = map_pose @ odom_pose.inverse()
                transforms = [build.transform(stamp, map_frame, ODOM_FRAME, _row(map_to_odom))]
                write(TF_TOPIC, stamp, typestore.types["tf2_msgs/msg/TFMessage"](transforms))
        for name, trajectory in poses.items():
            topic = f"/localizer/{name}/pose"
            for stamp, row in zip(trajectory.stamps_ns.tolist(), trajectory.rows, strict=True):
                write(topic, stamp, build.pose_stamped(stamp, map_frame, row))
    return counts
