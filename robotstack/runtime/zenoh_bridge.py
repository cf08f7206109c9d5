"""Distributed operation over Eclipse Zenoh (optional extra ``robotstack[zenoh]``).

:class:`ZenohBridge` publishes the stack's data under the key space of :mod:`robotstack.keyspace`
(payloads :mod:`robotstack.payloads.v1`) and accepts velocity setpoints;
:class:`RemoteLocalizerPublisher` runs on another machine and feeds a localizer's estimates to
the robot, where the ``zenoh-remote`` localizer hands them to the selector. Sessions are
configured explicitly (peer mode, multicast scouting off, listen/connect endpoints, an optional
Zenoh configuration file), so nothing leaves the hosts the user names.
Every payload is tagged with its encoding (``application/json``). With a
:class:`~robotstack.runtime.ros2_zenoh.Ros2Publisher`, the bridge also publishes the estimates as
CDR-encoded ROS 2 messages, and the selector's map→odom correction on their ``tf``.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping
from typing import Any

from robotstack.clock import Clock, StampMapper
from robotstack.errors import InputError
from robotstack.estimate import PoseEstimate
from robotstack.geometry import Pose2D
from robotstack.keyspace import ENCODING, key
from robotstack.payloads.v1 import (
    decode_setpoint,
    encode_diagnostic,
    encode_estimate,
    encode_json,
    encode_map_to_odom,
)
from robotstack.runtime.ros2_zenoh import Ros2Publisher
from robotstack.zenoh_session import open_session

__all__ = ["RemoteLocalizerPublisher", "ZenohBridge", "open_session"]


class ZenohBridge:
    """Publishes poses, selection, odometry, status and diagnostics of robot ``robot``, and keeps
    the newest velocity setpoint received on ``cmd/setpoint`` (stamp mapped into the stack
    clock at receipt). ``ros2``, when given, publishes the estimates and odometry as ROS 2
    messages too (closed with the bridge)."""

    def __init__(
        self, session: Any, *, robot: str, clock: Clock, ros2: Ros2Publisher | None = None
    ) -> None:
        self._session = session
        self._ros2 = ros2
        self._robot = robot
        self._clock = clock
        self._publishers: dict[str, Any] = {}
        self._lock = threading.Lock()
        self._mapper = StampMapper()
        self._setpoint: tuple[int, float, float] | None = None
        self.rejected_setpoints = 0
        self._subscriber = session.declare_subscriber(
            key(robot, "cmd", "setpoint"), self._on_setpoint
        )

    def _put(self, key_expr: str, payload: bytes) -> None:
        publisher = self._publishers.get(key_expr)
        if publisher is None:
            publisher = self._session.declare_publisher(key_expr, encoding=ENCODING)
            self._publishers[key_expr] = publisher
        publisher.put(payload)

    def publish_estimate(self, estimate: PoseEstimate) -> None:
        """A localizer's estimate under ``localizer/<source>/pose``."""
        self._put(key(self._robot, "localizer", estimate.source, "pose"), encode_estimate(estimate))
        if self._ros2 is not None:
            self._ros2.publish_pose(estimate)

    def publish_odometry(self, estimate: PoseEstimate) -> None:
        """The wheel-odometry estimate under ``odometry``."""
        self._put(key(self._robot, "odometry"), encode_estimate(estimate))
        if self._ros2 is not None:
            self._ros2.publish_odometry(estimate)

    def publish_map_to_odom(self, stamp_ns: int, map_frame: str, pose: Pose2D) -> None:
        """The selector's map→odom correction under ``map_to_odom`` (and on the ROS 2 ``tf``),
        valid from the selector step stamped ``stamp_ns`` (stack clock)."""
        self._put(key(self._robot, "map_to_odom"), encode_map_to_odom(stamp_ns, map_frame, pose))
        if self._ros2 is not None:
            self._ros2.publish_map_to_odom(stamp_ns, map_frame, pose)

    def publish_selection(self, stamp_ns: int, record: Mapping[str, Any]) -> None:
        """One selector step under ``selection``."""
        self._put(key(self._robot, "selection"), encode_json({"stamp_ns": stamp_ns, **record}))

    def publish_status(self, stamp_ns: int, record: Mapping[str, Any]) -> None:
        """Drive and safety state under ``status``."""
        self._put(key(self._robot, "status"), encode_json({"stamp_ns": stamp_ns, **record}))

    def publish_diagnostic(self, stamp_ns: int, text: str, *, fault: bool) -> None:
        """A state change or fault under ``diagnostics``."""
        self._put(key(self._robot, "diagnostics"), encode_diagnostic(stamp_ns, text, fault=fault))

    def _on_setpoint(self, sample: Any) -> None:
        received = self._clock.now_ns()
        try:
            stamp, v, omega = decode_setpoint(sample.payload.to_bytes(), where=str(sample.key_expr))
        except InputError:
            self.rejected_setpoints += 1
            return
        with self._lock:
            self._setpoint = (self._mapper.map(stamp, received), v, omega)

    def latest_setpoint(self, now_ns: int, max_age_ns: int) -> tuple[float, float] | None:
        """The newest setpoint ``(v_m_s, omega_rad_s)`` if it is younger than ``max_age_ns``."""
        with self._lock:
            setpoint = self._setpoint
        if setpoint is None or now_ns - setpoint[0] > max_age_ns:
            return None
        return setpoint[1], setpoint[2]

    def close(self) -> None:
        """Undeclare the subscriber and publishers (the session stays the caller's)."""
        self._subscriber.undeclare()
        for publisher in self._publishers.values():
            publisher.undeclare()
        self._publishers.clear()
        if self._ros2 is not None:
            self._ros2.close()


class RemoteLocalizerPublisher:
    """On a remote machine: sends estimates of a localizer to robot ``robot`` under
    ``remote/<name>/pose``. Stamps stay in the remote clock's domain; the robot maps them."""

    def __init__(self, session: Any, *, robot: str, name: str) -> None:
        self._publisher = session.declare_publisher(
            key(robot, "remote", name, "pose"), encoding=ENCODING
        )

    def publish(self, estimate: PoseEstimate) -> None:
        """Send one estimate."""
        self._publisher.put(encode_estimate(estimate))

    def close(self) -> None:
        """Undeclare the publisher."""
        self._publisher.undeclare()
