"""ROS 2 interop over Zenoh on loopback: the bridge's CDR payloads, on zenoh-bridge-ros2dds and
rmw_zenoh key expressions, decoded by a plain Zenoh subscriber with rosbags' deserializer; the
JSON payloads tagged application/json with the covariance."""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from zenoh_loopback import loopback_sessions, wait_until

from robotstack.clock import ManualClock
from robotstack.errors import InputError
from robotstack.estimate import ODOM_FRAME, PoseEstimate, Status
from robotstack.geometry import Pose2D, quaternion_to_yaw
from robotstack.keyspace import key
from robotstack.payloads.v1 import decode_estimate, decode_map_to_odom
from robotstack.runtime.ros2_messages import ROS_STAMP_MAX_NS, UNESTIMATED_VARIANCE
from robotstack.runtime.ros2_zenoh import Ros2Layout, Ros2Publisher, dds_type_name, ros_topic
from robotstack.runtime.zenoh_bridge import ZenohBridge

pytest.importorskip("zenoh")
rosbags_typesys = pytest.importorskip("rosbags.typesys")
STORE = rosbags_typesys.get_typestore(rosbags_typesys.Stores.ROS2_JAZZY)
OFFSET_NS = 1_766_000_000 * 10**9  # stack clock -> ROS time (ns since the Unix epoch)
COVARIANCE = np.array([[0.04, 0.01, 0.002], [0.01, 0.09, 0.003], [0.002, 0.003, 0.01]])


@pytest.fixture
def sessions() -> Iterator[tuple[Any, Any]]:
    with loopback_sessions() as pair:
        yield pair


def test_ros_names_and_the_documented_type_hash() -> None:
    assert ros_topic("chair1", "odom") == "/chair1/odom"
    assert ros_topic("", "localizer/map1/pose") == "/localizer/map1/pose"
    assert dds_type_name("nav_msgs/msg/Odometry") == "nav_msgs::msg::dds_::Odometry_"
    # rmw_zenoh's documented key of /chatter: rosbags computes the same RIHS01 hash
    assert STORE.hash_rihs01("std_msgs/msg/String") == (
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
    )


@pytest.mark.parametrize("layout", list(Ros2Layout))
def test_ros2_messages_decode_with_rosbags(sessions: Any, layout: Ros2Layout) -> None:
    robot_side, ros_side = sessions
    clock = ManualClock(10_000_000_000)
    ros2 = Ros2Publisher(robot_side, layout=layout, namespace="chair1", stamp_offset_ns=OFFSET_NS)
    bridge = ZenohBridge(robot_side, robot="chair1", clock=clock, ros2=ros2)
    samples: dict[str, list[Any]] = {}
    subscribers = [
        ros_side.declare_subscriber(
            expr, lambda s: samples.setdefault(str(s.key_expr), []).append(s)
        )
        for expr in ("chair1/**", "0/chair1/**", "robotstack/@v1/**")
    ]
    odom = [
        PoseEstimate(stamp, "wheel-odometry", ODOM_FRAME, Status.OK, pose)
        for stamp, pose in (
            (10_000_000_000, Pose2D(1.0, 0.0, 0.0)),
            (10_100_000_000, Pose2D(1.05, 0.0, 0.02)),
        )
    ]
    pose = PoseEstimate(
        10_100_000_000, "map1", "map1", Status.OK, Pose2D(3.0, -2.0, 2.5), covariance=COVARIANCE
    )
    odom_key = ros2.key_of("odom", "nav_msgs/msg/Odometry")
    pose_key = ros2.key_of("localizer/map1/pose", "geometry_msgs/msg/PoseWithCovarianceStamped")
    tf_key = ros2.key_of("tf", "tf2_msgs/msg/TFMessage")

    def publish() -> None:
        samples.clear()
        for estimate in odom:
            bridge.publish_odometry(estimate)
        bridge.publish_estimate(pose)

    try:
        assert wait_until(
            lambda: all(len(samples.get(k, [])) >= n for k, n in ((odom_key, 2), (pose_key, 1))),
            publish,
        )
    finally:
        for subscriber in subscribers:
            subscriber.undeclare()
        bridge.close()
    if layout is Ros2Layout.BRIDGE:
        assert odom_key == "chair1/odom" and tf_key == "chair1/tf"
        assert pose_key == "chair1/localizer/map1/pose"
    else:
        assert odom_key == (
            "0/chair1/odom/nav_msgs::msg::dds_::Odometry_/"
            + STORE.hash_rihs01("nav_msgs/msg/Odometry")
        )
        assert pose_key == (
            "0/chair1/localizer/map1/pose/geometry_msgs::msg::dds_::PoseWithCovarianceStamped_/"
            + STORE.hash_rihs01("geometry_msgs/msg/PoseWithCovarianceStamped")
        )
    assert {str(s.encoding) for k in (odom_key, pose_key, tf_key) for s in samples[k]} == {
        "application/cdr"
    }

    first, second = (
        STORE.deserialize_cdr(s.payload.to_bytes(), "nav_msgs/msg/Odometry")
        for s in samples[odom_key][:2]
    )
    assert (second.header.frame_id, second.child_frame_id) == ("odom", "base_link")
    stamp_ns = second.header.stamp.sec * 10**9 + second.header.stamp.nanosec
    assert stamp_ns == 10_100_000_000 + OFFSET_NS
    assert second.pose.pose.position.x == pytest.approx(1.05)
    assert second.twist.twist.linear.x == pytest.approx(0.5, rel=1e-3)  # 5 cm in 0.1 s
    assert second.twist.twist.angular.z == pytest.approx(0.2)
    assert not second.pose.covariance.any()  # wheel odometry gives none: ROS's "unknown"
    assert first.twist.twist.linear.x == 0.0

    message = STORE.deserialize_cdr(
        samples[pose_key][0].payload.to_bytes(), "geometry_msgs/msg/PoseWithCovarianceStamped"
    )
    q = message.pose.pose.orientation
    assert message.header.frame_id == "map1"
    assert (message.pose.pose.position.x, message.pose.pose.position.y) == (3.0, -2.0)
    assert quaternion_to_yaw(q.x, q.y, q.z, q.w) == pytest.approx(2.5)
    full = message.pose.covariance.reshape(6, 6)
    np.testing.assert_array_equal(full[np.ix_((0, 1, 5), (0, 1, 5))], COVARIANCE)
    assert [full[i, i] for i in (2, 3, 4)] == [UNESTIMATED_VARIANCE] * 3

    tf = STORE.deserialize_cdr(samples[tf_key][-1].payload.to_bytes(), "tf2_msgs/msg/TFMessage")
    (transform,) = tf.transforms
    assert (transform.header.frame_id, transform.child_frame_id) == ("odom", "base_link")
    assert transform.transform.translation.x == pytest.approx(1.05)

    for sample in samples[odom_key][:2]:
        attachment = sample.attachment
        if layout is Ros2Layout.BRIDGE:
            assert attachment is None
            continue
        raw = attachment.to_bytes()
        assert len(raw) == 33 and raw[16] == 16
        sequence, stamp = struct.unpack_from("<qq", raw)
        decoded = STORE.deserialize_cdr(sample.payload.to_bytes(), "nav_msgs/msg/Odometry")
        assert stamp == decoded.header.stamp.sec * 10**9 + decoded.header.stamp.nanosec
        assert sequence >= 1
    if layout is Ros2Layout.RMW_ZENOH:
        sequences = [
            struct.unpack_from("<q", s.attachment.to_bytes())[0] for s in samples[odom_key]
        ]
        assert sequences == sorted(sequences) and len(set(sequences)) == len(sequences)

    # the JSON payloads beside them: tagged, with the covariance
    json_sample = samples[key("chair1", "localizer", "map1", "pose")][0]
    assert str(json_sample.encoding) == "application/json"
    decoded_json = decode_estimate(json_sample.payload.to_bytes(), where="test")
    np.testing.assert_array_equal(decoded_json.covariance, COVARIANCE)


def _liveliness_keys(session: Any) -> set[str]:
    return {
        str(reply.ok.key_expr) for reply in session.liveliness().get("@ros2_lv/0/**") if reply.ok
    }


@pytest.mark.parametrize("layout", list(Ros2Layout))
def test_rmw_zenoh_liveliness_tokens_announce_node_and_publishers(
    sessions: Any, layout: Ros2Layout
) -> None:
    robot_side, ros_side = sessions
    ros2 = Ros2Publisher(robot_side, layout=layout, namespace="chair1", stamp_offset_ns=OFFSET_NS)
    odometry = PoseEstimate(10**9, "wheel-odometry", ODOM_FRAME, Status.OK, Pose2D(1, 2, 0.3))
    zid = str(robot_side.zid())
    node = f"@ros2_lv/0/{zid}/0/0/NN/%/%chair1/robotstack"
    try:
        ros2.publish_odometry(odometry)  # declares odom (entity 1) and tf (entity 2)
        if layout is Ros2Layout.BRIDGE:  # zenoh-bridge-ros2dds announces on DDS itself
            assert not wait_until(
                lambda: bool(_liveliness_keys(ros_side)), lambda: None, timeout_s=0.5
            )
            return
        odom_type, tf_type = "nav_msgs/msg/Odometry", "tf2_msgs/msg/TFMessage"
        expected = {
            node,
            f"@ros2_lv/0/{zid}/0/1/MP/%/%chair1/robotstack/%chair1%odom/"
            f"nav_msgs::msg::dds_::Odometry_/{STORE.hash_rihs01(odom_type)}/::,10:,:,:,,",
            f"@ros2_lv/0/{zid}/0/2/MP/%/%chair1/robotstack/%chair1%tf/"
            f"tf2_msgs::msg::dds_::TFMessage_/{STORE.hash_rihs01(tf_type)}/::,10:,:,:,,",
        }
        keys: set[str] = set()

        def query() -> None:
            keys.clear()
            keys.update(_liveliness_keys(ros_side))

        assert wait_until(lambda: keys == expected, query), keys
        # each token parses as rmw_zenoh's graph cache splits it: 13 chunks, the data key's parts
        odom_token = next(k for k in keys if "%odom" in k).split("/")
        assert len(odom_token) == 13 and odom_token[5] == "MP"
        data_key = ros2.key_of("odom", odom_type).split("/")
        assert odom_token[9] == "%" + "%".join(data_key[1:-2])  # the topic, mangled
        assert odom_token[10:12] == data_key[-2:]  # type name and hash
    finally:
        ros2.close()
    assert wait_until(lambda: not keys, query)  # undeclared with the publisher


def test_map_to_odom_goes_out_on_tf_with_its_stamp(sessions: Any) -> None:
    robot_side, ros_side = sessions
    clock = ManualClock(10_000_000_000)
    ros2 = Ros2Publisher(robot_side, namespace="chair1", stamp_offset_ns=OFFSET_NS)
    bridge = ZenohBridge(robot_side, robot="chair1", clock=clock, ros2=ros2)
    samples: dict[str, list[Any]] = {}
    subscribers = [
        ros_side.declare_subscriber(
            expr, lambda s: samples.setdefault(str(s.key_expr), []).append(s)
        )
        for expr in ("chair1/tf", key("chair1", "map_to_odom"))
    ]
    try:
        # both keys are waited for: the two samples travel apart and either may land first
        assert wait_until(
            lambda: all(samples.get(k) for k in ("chair1/tf", key("chair1", "map_to_odom"))),
            lambda: bridge.publish_map_to_odom(9_950_000_000, "map2", Pose2D(0.5, -0.25, 0.1)),
        ), sorted(samples)
    finally:
        for subscriber in subscribers:
            subscriber.undeclare()
        bridge.close()
    tf = STORE.deserialize_cdr(
        samples["chair1/tf"][-1].payload.to_bytes(), "tf2_msgs/msg/TFMessage"
    )
    (transform,) = tf.transforms
    assert (transform.header.frame_id, transform.child_frame_id) == ("map2", "odom")
    stamp = transform.header.stamp
    assert stamp.sec * 10**9 + stamp.nanosec == 9_950_000_000 + OFFSET_NS
    assert (transform.transform.translation.x, transform.transform.translation.y) == (0.5, -0.25)
    r = transform.transform.rotation
    assert quaternion_to_yaw(r.x, r.y, r.z, r.w) == pytest.approx(0.1)
    (json_sample,) = samples[key("chair1", "map_to_odom")][-1:]
    assert str(json_sample.encoding) == "application/json"
    correction = decode_map_to_odom(json_sample.payload.to_bytes(), where="test")
    assert (correction.stamp_ns, correction.frame) == (9_950_000_000, "map2")


@pytest.mark.parametrize(
    ("stamp_ns", "shown"),
    [(2**31 * 10**9, "2147483648.000 s"), (-1, "-0.000 s"), (-(10**9) - 1, "-1.000 s")],
)
def test_stamps_a_ros_header_cannot_hold_are_refused(stamp_ns: int, shown: str) -> None:
    ros2 = Ros2Publisher(FakeZenoh(), stamp_offset_ns=0)
    estimate = PoseEstimate(stamp_ns, "map1", "map", Status.OK, Pose2D(0, 0, 0))
    with pytest.raises(InputError, match="2038-01-19T03:14:07Z") as raised:
        ros2.publish_pose(estimate)
    assert raised.value.field == "stamp" and f"{stamp_ns} ns ({shown}" in str(raised.value)
    ros2.publish_pose(replace(estimate, stamp_ns=ROS_STAMP_MAX_NS))  # the last one ROS holds
    assert ROS_STAMP_MAX_NS == 2_147_483_647_999_999_999


class FakeZenoh:
    """A session that declares publishers that drop everything."""

    def declare_publisher(self, key: str, encoding: str) -> Any:
        class Publisher:
            def put(self, payload: bytes, attachment: bytes | None = None) -> None:
                pass

            def undeclare(self) -> None:
                pass

        return Publisher()
