"""ROS 2 interop over Zenoh: the stack's estimates as CDR-encoded standard ROS 2 messages
(:mod:`robotstack.runtime.ros2_messages`), on the key expressions of the two ways ROS 2 speaks
Zenoh (optional extras ``robotstack[zenoh]`` and ``robotstack[rosbag]``):

- :attr:`Ros2Layout.BRIDGE`, ``zenoh-bridge-ros2dds``: the key is the ROS topic without its
  leading slash (``chair1/odom`` for ``/chair1/odom``), the payload the CDR bytes with their
  encapsulation header; a bridge on a ROS 2 machine republishes them as DDS topics;
- :attr:`Ros2Layout.RMW_ZENOH`, ROS 2's Zenoh middleware (``rmw_zenoh_cpp``, Jazzy and later):
  ``<domain_id>/<topic>/<pkg>::msg::dds_::<Name>_/<RIHS01 type hash>``, with the attachment its
  subscribers require (sequence number, source timestamp, a 16-byte publisher id), and the
  liveliness tokens its graph cache reads (``ros2 node list``, ``ros2 topic list``): a node
  ``robotstack`` in the namespace, and a publisher on each topic once it is first published
  (:func:`node_token`, :func:`publisher_token`; the format of rmw_zenoh's design document,
  "Graph Cache").

Topics, relative to ``namespace``: ``odom`` (``nav_msgs/msg/Odometry``, the wheel odometry with
its body twist from consecutive estimates), ``tf`` (``tf2_msgs/msg/TFMessage``, odom→base_link
with each odometry estimate, map→odom when the selector changes it),
``localizer/<name>/pose`` (``geometry_msgs/msg/PoseWithCovarianceStamped``, each map
localizer's pose in its frame). Header stamps are the estimate's stack-clock stamp plus
``stamp_offset_ns`` (the caller's offset to ROS time, ns since the Unix epoch).
"""

from __future__ import annotations

import enum
import hashlib
import struct
from typing import Any

from robotstack.clock import NS_PER_S
from robotstack.estimate import ODOM_FRAME, PoseEstimate
from robotstack.geometry import Pose2D
from robotstack.runtime.ros2_messages import BASE_FRAME, RosMessages, body_twist, pose_row

#: The Zenoh encoding of the payloads.
CDR_ENCODING = "application/cdr"
_GID_BYTES = 16
#: rmw_zenoh's hermetic admin space of liveliness tokens.
LIVELINESS_PREFIX = "@ros2_lv"
#: The ROS 2 node the publishers belong to (in the publisher's namespace).
NODE_NAME = "robotstack"
#: The publishers' QoS in rmw_zenoh's compact form (its ``qos_to_keyexpr``: each field that
#: equals rmw_zenoh's default is left empty): reliable, volatile, keep last 10 (ROS 2's default
#: depth; rmw_zenoh's own default is 42), infinite deadline, lifespan and lease, automatic
#: liveliness.
QOS_KEYEXPR = "::,10:,:,:,,"


class Ros2Layout(enum.Enum):
    """Which key expressions (see the module docstring)."""

    BRIDGE = "bridge"
    RMW_ZENOH = "rmw_zenoh"


def ros_topic(namespace: str, name: str) -> str:
    """The fully qualified ROS topic ``/<namespace>/<name>`` (no namespace: ``/<name>``)."""
    parts = [p for p in (*namespace.split("/"), *name.split("/")) if p]
    return "/" + "/".join(parts)


def dds_type_name(msgtype: str) -> str:
    """ROS 2's DDS type name: ``nav_msgs/msg/Odometry`` → ``nav_msgs::msg::dds_::Odometry_``."""
    package, kind, name = msgtype.split("/")
    return f"{package}::{kind}::dds_::{name}_"


def topic_key(
    layout: Ros2Layout, topic: str, msgtype: str, *, store: Any, domain_id: int = 0
) -> str:
    """The Zenoh key expression of ROS topic ``topic`` carrying ``msgtype`` in ``layout``."""
    name = topic.strip("/")
    if layout is Ros2Layout.BRIDGE:
        return name
    return f"{domain_id}/{name}/{dds_type_name(msgtype)}/{store.hash_rihs01(msgtype)}"


def _mangle(name: str) -> str:
    """rmw_zenoh's mangled name: every ``/`` replaced by ``%``."""
    return name.replace("/", "%")


def node_token(domain_id: int, zid: str, namespace: str) -> str:
    """The liveliness key of node :data:`NODE_NAME` (node id 0) in ``namespace`` of session
    ``zid``: ``@ros2_lv/<domain>/<zid>/0/0/NN/%/<mangled namespace>/robotstack``."""
    ns = _mangle(ros_topic(namespace, ""))
    return f"{LIVELINESS_PREFIX}/{domain_id}/{zid}/0/0/NN/%/{ns}/{NODE_NAME}"


def publisher_token(
    domain_id: int,
    zid: str,
    namespace: str,
    *,
    entity_id: int,
    topic: str,
    msgtype: str,
    store: Any,
) -> str:
    """The liveliness key of the node's publisher ``entity_id`` on ROS topic ``topic`` (fully
    qualified) carrying ``msgtype``: the node's key with ``MP`` for ``NN``, then the mangled
    topic, the DDS type name, the RIHS01 type hash and :data:`QOS_KEYEXPR`."""
    ns = _mangle(ros_topic(namespace, ""))
    return "/".join(
        (
            f"{LIVELINESS_PREFIX}/{domain_id}/{zid}/0/{entity_id}/MP/%/{ns}/{NODE_NAME}",
            _mangle(topic),
            dds_type_name(msgtype),
            store.hash_rihs01(msgtype),
            QOS_KEYEXPR,
        )
    )


def rmw_zenoh_attachment(sequence: int, stamp_ns: int, gid: bytes) -> bytes:
    """rmw_zenoh's attachment (zenoh-cpp ext serialization): int64 sequence number, int64
    source timestamp (ns since the Unix epoch), the 16-byte publisher id as a sequence (its
    LEB128 length, 16, first); little-endian, 33 bytes."""
    if len(gid) != _GID_BYTES:
        raise ValueError(f"gid must be {_GID_BYTES} bytes, got {len(gid)}")
    return struct.pack("<qqB", sequence, stamp_ns, _GID_BYTES) + gid


class _TopicPublisher:
    def __init__(self, session: Any, key: str, *, token: str | None) -> None:
        """``token``: the rmw_zenoh liveliness key to declare (``None``: bridge layout)."""
        self.key = key
        self._publisher = session.declare_publisher(key, encoding=CDR_ENCODING)
        self._gid = hashlib.sha256(key.encode()).digest()[:_GID_BYTES] if token else None
        self._token = None if token is None else session.liveliness().declare_token(token)
        self._sequence = 0

    def put(self, payload: bytes, stamp_ns: int) -> None:
        self._sequence += 1
        if self._gid is None:
            self._publisher.put(payload)
        else:
            attachment = rmw_zenoh_attachment(self._sequence, stamp_ns, self._gid)
            self._publisher.put(payload, attachment=attachment)

    def undeclare(self) -> None:
        self._publisher.undeclare()
        if self._token is not None:
            self._token.undeclare()


class Ros2Publisher:
    """Publishes the stack's estimates as ROS 2 messages on a Zenoh session (the caller's)."""

    def __init__(
        self,
        session: Any,
        *,
        layout: Ros2Layout = Ros2Layout.BRIDGE,
        namespace: str = "",
        domain_id: int = 0,
        stamp_offset_ns: int = 0,
        messages: RosMessages | None = None,
    ) -> None:
        if not 0 <= domain_id <= 232:
            raise ValueError(f"ROS domain id must be in 0..232, got {domain_id}")
        self._session = session
        self.layout = layout
        self._namespace = namespace
        self._domain_id = domain_id
        self._offset_ns = stamp_offset_ns
        self._build = messages or RosMessages()
        self._topics: dict[str, _TopicPublisher] = {}
        self._previous_odometry: tuple[int, Pose2D] | None = None
        self._zid = ""
        self._node_token = None
        if layout is Ros2Layout.RMW_ZENOH:
            self._zid = str(session.zid())
            self._node_token = session.liveliness().declare_token(
                node_token(domain_id, self._zid, namespace)
            )

    def key_of(self, name: str, msgtype: str) -> str:
        """The key expression of topic ``name`` (relative to the namespace)."""
        return topic_key(
            self.layout,
            ros_topic(self._namespace, name),
            msgtype,
            store=self._build.store,
            domain_id=self._domain_id,
        )

    def _put(self, name: str, message: Any, stamp_ns: int) -> None:
        topic = self._topics.get(name)
        if topic is None:
            msgtype = message.__msgtype__
            token = None
            if self.layout is Ros2Layout.RMW_ZENOH:
                token = publisher_token(
                    self._domain_id,
                    self._zid,
                    self._namespace,
                    entity_id=len(self._topics) + 1,
                    topic=ros_topic(self._namespace, name),
                    msgtype=msgtype,
                    store=self._build.store,
                )
            topic = _TopicPublisher(self._session, self.key_of(name, msgtype), token=token)
            self._topics[name] = topic
        topic.put(self._build.serialize(message), stamp_ns)

    def publish_odometry(self, estimate: PoseEstimate) -> None:
        """``odom`` and ``tf`` (odom→base_link) of a wheel-odometry estimate with a pose."""
        if estimate.pose is None:
            return
        stamp = estimate.stamp_ns + self._offset_ns
        previous = self._previous_odometry
        twist = (0.0, 0.0, 0.0)
        if previous is not None:
            dt_s = (estimate.stamp_ns - previous[0]) / NS_PER_S
            twist = body_twist(previous[1], estimate.pose, dt_s)
        self._previous_odometry = (estimate.stamp_ns, estimate.pose)
        row = pose_row(estimate.pose)
        odometry = self._build.odometry(stamp, estimate.frame, row, twist, estimate.covariance)
        self._put("odom", odometry, stamp)
        transform = self._build.transform(stamp, estimate.frame, BASE_FRAME, row)
        self._put("tf", self._build.tf([transform]), stamp)

    def publish_map_to_odom(self, stamp_ns: int, map_frame: str, pose: Pose2D) -> None:
        """``tf`` with the selector's ``map_frame``→odom correction, valid from ``stamp_ns``
        (stack clock)."""
        stamp = stamp_ns + self._offset_ns
        transform = self._build.transform(stamp, map_frame, ODOM_FRAME, pose_row(pose))
        self._put("tf", self._build.tf([transform]), stamp)

    def publish_pose(self, estimate: PoseEstimate) -> None:
        """``localizer/<source>/pose`` of a map localizer's estimate with a pose."""
        if estimate.pose is None:
            return
        stamp = estimate.stamp_ns + self._offset_ns
        message = self._build.pose_with_covariance(estimate, stamp)
        self._put(f"localizer/{estimate.source}/pose", message, stamp)

    def close(self) -> None:
        """Undeclare the publishers and liveliness tokens (the session stays the caller's)."""
        for topic in self._topics.values():
            topic.undeclare()
        self._topics.clear()
        if self._node_token is not None:
            self._node_token.undeclare()
            self._node_token = None
