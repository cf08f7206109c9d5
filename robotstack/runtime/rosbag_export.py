"""ROS 2 bag export of a run's TUM trajectories, with the pure-Python ``rosbags`` package
(optional extra; no ROS installation needed).

Topics (CDR, ROS 2 Humble message definitions, the messages of
:mod:`robotstack.runtime.ros2_messages`; bag stamps = the TUM stamps in ns); storage SQLite 3 or
MCAP:

- ``/odom`` (``nav_msgs/msg/Odometry``, frame ``odom``, child ``base_link``): the wheel odometry,
  its twist (body frame, m/s and rad/s) from consecutive poses; TUM files carry no covariance,
  so both covariances are all zeros, ROS's "covariance unknown";
- ``/tf`` (``tf2_msgs/msg/TFMessage``): odom→base_link at every odometry pose and, when a
  selected trajectory is given, map→odom at each selected pose (the selected map→base_link
  composed with the inverse of the odometry interpolated at that stamp; planar, REP-105);
- ``/localizer/<name>/pose`` (``geometry_msgs/msg/PoseStamped``, frame ``map``): every pose
  trajectory as it is (3-D rows kept), the selected one as ``selected``.

A stamp that a ROS 2 header cannot hold (before 1970, past 2038-01-19T03:14:07Z) is refused
before the bag folder is made.
"""

from __future__ import annotations

import bisect
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from robotstack.clock import NS_PER_S
from robotstack.errors import InputError, RobotstackError
from robotstack.estimate import ODOM_FRAME
from robotstack.geometry import Pose2D
from robotstack.runtime.ros2_messages import (
    BASE_FRAME,
    RosMessages,
    body_twist,
    check_ros_stamp,
    pose_row,
)
from robotstack.tum import Trajectory

ODOM_TOPIC = "/odom"
TF_TOPIC = "/tf"
#: Bag storage formats: rosbag2's default SQLite 3 database or MCAP (one ``.mcap`` file in the
#: bag folder, what ``ros2 bag record`` writes by default since Iron).
STORAGES = ("sqlite3", "mcap")


def _writer() -> Any:
    """The rosbags ``Writer`` and its storage plugins (a clear error when not installed)."""
    try:
        from rosbags.rosbag2 import StoragePlugin, Writer
    except ImportError as exc:
        raise RobotstackError(
            "ROS 2 bag export needs the 'rosbags' package: pip install 'robotstack[rosbag]'"
        ) from exc
    return Writer, {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}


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
    odom_frame: str = ODOM_FRAME,
    storage: str = "sqlite3",
) -> dict[str, int]:
    """Write a ROS 2 bag (folder ``out``, ``storage`` one of :data:`STORAGES`) with the topics
    of the module docstring; returns the message count per topic. ``out`` must not exist yet.
    ``odom_frame`` defaults to the frame of the stack's wheel odometry (what a recording's
    ``/tf`` names)."""
    out = Path(out)
    if storage not in STORAGES:
        raise InputError(f"unknown storage {storage!r} (known: {', '.join(STORAGES)})")
    if out.exists():
        raise InputError("already exists: give a new folder for the bag", source=str(out))
    poses = dict(poses or {})
    if selected is not None:
        if "selected" in poses:
            raise InputError("'selected' is given twice", field="selected")
        poses["selected"] = selected
    if odometry is None and not poses:
        raise InputError("nothing to export: give odometry or pose trajectories")
    for label, trajectory in (("odometry", odometry), *poses.items()):
        if trajectory is not None and len(trajectory):  # stamps increase: the ends suffice
            for stamp in (int(trajectory.stamps_ns[0]), int(trajectory.stamps_ns[-1])):
                check_ros_stamp(stamp, source=f"trajectory {label!r}")
    writer_class, plugins = _writer()
    build = RosMessages()
    typestore = build.store
    counts: dict[str, int] = {}
    with writer_class(out, version=8, storage_plugin=plugins[storage]) as writer:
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
                write(ODOM_TOPIC, stamp, build.odometry(stamp, odom_frame, row, twist))
                transform = build.transform(stamp, odom_frame, BASE_FRAME, row)
                write(TF_TOPIC, stamp, build.tf([transform]))
        if selected is not None and odometry is not None:
            for stamp, map_pose in zip(
                selected.stamps_ns.tolist(), selected.poses2d(), strict=True
            ):
                odom_pose = odom_at(odometry, odom_poses, stamp)
                if odom_pose is None:
                    continue
                map_to_odom = map_pose @ odom_pose.inverse()
                transform = build.transform(stamp, map_frame, odom_frame, pose_row(map_to_odom))
                write(TF_TOPIC, stamp, build.tf([transform]))
        for name, trajectory in poses.items():
            topic = f"/localizer/{name}/pose"
            for stamp, row in zip(trajectory.stamps_ns.tolist(), trajectory.rows, strict=True):
                write(topic, stamp, build.pose_stamped(stamp, map_frame, row))
    return counts
