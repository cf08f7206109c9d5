"""ROS 2 standard messages of the stack's poses, CDR-encoded with the pure-Python ``rosbags``
package (optional extra ``robotstack[rosbag]``; no ROS installation needed), shared by the bag
export (:mod:`robotstack.runtime.rosbag_export`) and the ROS 2 publisher on Zenoh
(:mod:`robotstack.runtime.ros2_zenoh`).

Covariances follow the ROS convention (``sensor_msgs`` message documentation): a covariance the
stack does not know is all zeros ("covariance unknown"); a known planar (x, y, yaw) covariance
fills rows/columns 0, 1 and 5 of the 6x6 matrix (x, y, z, roll, pitch, yaw; m², rad²), with
:data:`UNESTIMATED_VARIANCE` on the diagonal of z, roll and pitch, which a planar localizer does
not estimate (the value ROS 2D drivers and ``robot_localization`` users put there).

Header stamps are ROS time, ``builtin_interfaces/msg/Time``: int32 seconds since the Unix epoch
and uint32 nanoseconds, so a stamp before 1970 or past 2038-01-19T03:14:07Z has no ROS 2
spelling; :func:`check_ros_stamp` refuses it (an :class:`InputError` naming the stamp) rather
than let it wrap round to a wrong time.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from robotstack.clock import NS_PER_S
from robotstack.errors import InputError, RobotstackError
from robotstack.estimate import PoseEstimate
from robotstack.geometry import Pose2D, yaw_to_quaternion

BASE_FRAME = "base_link"
#: Variance (m², rad²) of z, roll and pitch in a known planar covariance: not estimated.
UNESTIMATED_VARIANCE = 1e6
_PLANAR = (0, 1, 5)  # x, y, yaw in ROS's 6x6 (x, y, z, roll, pitch, yaw)
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_WITH_COVARIANCE = "geometry_msgs/msg/PoseWithCovarianceStamped"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
#: The latest ROS 2 header stamp (ns since the Unix epoch): int32 seconds, 2038-01-19T03:14:07Z.
ROS_STAMP_MAX_NS = (2**31 - 1) * NS_PER_S + NS_PER_S - 1


def check_ros_stamp(stamp_ns: int, *, source: str | None = None) -> None:
    """Refuse a stamp (ns since the Unix epoch) that a ROS 2 header cannot hold: negative or
    past :data:`ROS_STAMP_MAX_NS` (see the module docstring); ``source`` names its data."""
    if not 0 <= stamp_ns <= ROS_STAMP_MAX_NS:
        raise InputError(
            f"{stamp_ns} ns ({stamp_ns / NS_PER_S:.3f} s since the Unix epoch) is outside a "
            "ROS 2 header's time, int32 seconds: 1970-01-01T00:00:00Z to 2038-01-19T03:14:07Z",
            source=source,
            field="stamp",
        )


def typestore() -> Any:
    """A ``rosbags`` type store of ROS 2 Humble's message definitions (the standard messages
    used here are identical in Jazzy: same RIHS01 hashes); a clear error without ``rosbags``."""
    try:
        from rosbags.typesys import Stores, get_typestore
    except ImportError as exc:
        raise RobotstackError(
            "ROS 2 messages need the 'rosbags' package: pip install 'robotstack[rosbag]'"
        ) from exc
    return get_typestore(Stores.ROS2_HUMBLE)


def ros_covariance(planar: NDArray[np.float64] | None) -> NDArray[np.float64]:
    """ROS's row-major 6x6 pose covariance (36,) of a 3x3 (x, y, yaw) covariance, or all zeros
    ("unknown") for ``None`` (see the module docstring)."""
    full = np.zeros((6, 6), dtype=np.float64)
    if planar is not None:
        full[np.ix_(_PLANAR, _PLANAR)] = planar
        for i in (2, 3, 4):
            full[i, i] = UNESTIMATED_VARIANCE
    return full.reshape(36)


def pose_row(pose: Pose2D) -> NDArray[np.float64]:
    """``(x, y, z, qx, qy, qz, qw)`` of a planar pose (z = 0)."""
    return np.array([pose.x, pose.y, 0.0, *yaw_to_quaternion(pose.yaw)])


class RosMessages:
    """Builders of ROS 2 messages from the stack's poses; ``rows`` are ``(x, y, z, qx, qy, qz,
    qw)`` in metres (TUM's pose columns); stamps are ns in the time base the caller chose."""

    def __init__(self, store: Any | None = None) -> None:
        self.store = store if store is not None else typestore()
        self.t = self.store.types

    def header(self, stamp_ns: int, frame: str) -> Any:
        """A ``std_msgs/msg/Header``; a stamp ROS 2 cannot hold raises (:func:`check_ros_stamp`)."""
        check_ros_stamp(stamp_ns, source=f"header of frame {frame!r}")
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
        """A ``geometry_msgs/msg/TransformStamped`` parent→child."""
        x, y, z, qx, qy, qz, qw = (float(v) for v in row)
        return self.t["geometry_msgs/msg/TransformStamped"](
            header=self.header(stamp_ns, parent),
            child_frame_id=child,
            transform=self.t["geometry_msgs/msg/Transform"](
                translation=self.vector(x, y, z),
                rotation=self.t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
            ),
        )

    def tf(self, transforms: list[Any]) -> Any:
        """A ``tf2_msgs/msg/TFMessage`` of transforms."""
        return self.t[TF_MESSAGE](transforms=transforms)

    def odometry(
        self,
        stamp_ns: int,
        frame: str,
        row: NDArray[np.float64],
        twist: tuple[float, float, float],
        covariance: NDArray[np.float64] | None = None,
    ) -> Any:
        """A ``nav_msgs/msg/Odometry`` frame→base_link with the body twist (vx, vy m/s,
        omega rad/s); the twist's covariance is unknown (zeros)."""
        return self.t[ODOMETRY](
            header=self.header(stamp_ns, frame),
            child_frame_id=BASE_FRAME,
            pose=self.t["geometry_msgs/msg/PoseWithCovariance"](
                pose=self.pose(row), covariance=ros_covariance(covariance)
            ),
            twist=self.t["geometry_msgs/msg/TwistWithCovariance"](
                twist=self.t["geometry_msgs/msg/Twist"](
                    linear=self.vector(twist[0], twist[1], 0.0),
                    angular=self.vector(0.0, 0.0, twist[2]),
                ),
                covariance=ros_covariance(None),
            ),
        )

    def pose_stamped(self, stamp_ns: int, frame: str, row: NDArray[np.float64]) -> Any:
        """A ``geometry_msgs/msg/PoseStamped``."""
        return self.t["geometry_msgs/msg/PoseStamped"](
            header=self.header(stamp_ns, frame), pose=self.pose(row)
        )

    def pose_with_covariance(self, estimate: PoseEstimate, stamp_ns: int) -> Any:
        """A ``geometry_msgs/msg/PoseWithCovarianceStamped`` of an estimate with a pose, in its
        frame, stamped ``stamp_ns``."""
        if estimate.pose is None:
            raise ValueError(f"estimate from {estimate.source!r} has no pose")
        return self.t[POSE_WITH_COVARIANCE](
            header=self.header(stamp_ns, estimate.frame),
            pose=self.t["geometry_msgs/msg/PoseWithCovariance"](
                pose=self.pose(pose_row(estimate.pose)),
                covariance=ros_covariance(estimate.covariance),
            ),
        )

    def serialize(self, message: Any) -> bytes:
        """CDR bytes (little-endian, with the 4-byte encapsulation header)."""
        return bytes(self.store.serialize_cdr(message, message.__msgtype__))


def body_twist(previous: Pose2D, current: Pose2D, dt_s: float) -> tuple[float, float, float]:
    """Body-frame (vx m/s, vy m/s, omega rad/s) that moves ``previous`` to ``current`` in
    ``dt_s``; zero when ``dt_s`` is not positive."""
    if dt_s <= 0:
        return (0.0, 0.0, 0.0)
    delta = current.relative_to(previous)
    return (delta.x / dt_s, delta.y / dt_s, delta.yaw / dt_s)
