"""``robotstack export-bag``: TUM trajectories of a run into a ROS 2 bag, read back with
rosbags: message counts, poses, odometry twist, and map->odom composing with odom->base_link to
the selected pose."""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from robotstack.cli.export_bag import export_bag
from robotstack.cli.scenario import scenario
from robotstack.errors import InputError
from robotstack.estimate import ODOM_FRAME
from robotstack.geometry import Pose2D, quaternion_to_yaw
from robotstack.runtime.ros2_messages import ROS_STAMP_MAX_NS
from robotstack.runtime.rosbag_export import export_bag as write_bag
from robotstack.tum import read_tum


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("scenario")
    result = CliRunner().invoke(scenario, ["--laps", "1", "--out", str(out)])
    assert result.exit_code == 0, result.output
    return out


def _pose(msg: object) -> Pose2D:
    p, q = msg.position, msg.orientation  # type: ignore[attr-defined]
    return Pose2D(p.x, p.y, quaternion_to_yaw(q.x, q.y, q.z, q.w))


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_export_bag_round_trip(run: Path, tmp_path: Path, storage: str) -> None:
    bag = tmp_path / "bag"
    result = CliRunner().invoke(
        export_bag,
        [
            str(bag),
            *("--storage", storage),
            *("--odometry", str(run / "odom.tum"), "--selected", str(run / "selected.tum")),
            *("--pose", f"map1={run / 'map1.tum'}", "--pose", f"gt={run / 'gt.tum'}"),
        ],
        catch_exceptions=False,
    )
    assert result.exit_code == 0, result.output
    odom, selected, map1 = (read_tum(run / f"{n}.tum") for n in ("odom", "selected", "map1"))
    store = get_typestore(Stores.ROS2_HUMBLE)
    counts: Counter[str] = Counter()
    odom_msgs, map_to_odom, selected_msgs = [], {}, {}
    with Reader(bag) as reader:
        for connection, stamp, raw in reader.messages():
            msg = store.deserialize_cdr(raw, connection.msgtype)
            counts[connection.topic] += 1
            if connection.topic == "/odom":
                assert msg.header.frame_id == "odom" and msg.child_frame_id == "base_link"
                # TUM carries no covariance: all zeros, ROS's "covariance unknown"
                assert not msg.pose.covariance.any() and not msg.twist.covariance.any()
                odom_msgs.append((stamp, msg))
            elif connection.topic == "/tf":
                (tf,) = msg.transforms
                if tf.header.frame_id == "map":
                    assert tf.child_frame_id == "odom"
                    t, r = tf.transform.translation, tf.transform.rotation
                    map_to_odom[stamp] = Pose2D(t.x, t.y, quaternion_to_yaw(r.x, r.y, r.z, r.w))
            elif connection.topic == "/localizer/selected/pose":
                selected_msgs[stamp] = _pose(msg.pose)
    suffix = {"sqlite3": ".db3", "mcap": ".mcap"}[storage]
    assert [p.suffix for p in bag.iterdir() if p.name != "metadata.yaml"] == [suffix]
    assert counts["/odom"] == len(odom)
    assert counts["/localizer/map1/pose"] == len(map1)
    assert counts["/localizer/selected/pose"] == len(selected)
    assert counts["/tf"] == len(odom) + len(map_to_odom) and len(map_to_odom) >= len(selected) - 2
    stamps = [s for s, _ in odom_msgs]
    assert stamps == [int(s) for s in odom.stamps_ns]
    np.testing.assert_allclose(
        [m.pose.pose.position.x for _, m in odom_msgs], odom.rows[:, 0], atol=1e-9
    )
    # the twist moves each odometry pose to the next
    middle = len(odom_msgs) // 2  # the scenario stands still for its first 10 s
    (s0, m0), (s1, m1) = odom_msgs[middle], odom_msgs[middle + 1]
    dt = (s1 - s0) / 1e9
    v = m1.twist.twist.linear.x
    predicted = _pose(m0.pose.pose) @ Pose2D(v * dt, m1.twist.twist.linear.y * dt, 0.0)
    assert predicted.distance_to(_pose(m1.pose.pose)) < 1e-6
    assert v > 0.1  # the scenario drives forward
    # REP-105: map->odom composed with odom->base_link (interpolated) is the selected pose
    odom_stamps = odom.stamps_ns
    odom_poses = odom.poses2d()
    for stamp, correction in map_to_odom.items():
        i = int(np.searchsorted(odom_stamps, stamp))
        t0, t1 = int(odom_stamps[i - 1]), int(odom_stamps[i])
        at = odom_poses[i - 1].interpolate(odom_poses[i], (stamp - t0) / (t1 - t0))
        composed = correction @ at
        assert composed.distance_to(selected_msgs[stamp]) < 1e-6
        assert abs(math.remainder(composed.yaw - selected_msgs[stamp].yaw, math.tau)) < 1e-6


def test_export_bag_odom_frame_is_the_stacks_and_can_be_named(run: Path, tmp_path: Path) -> None:
    """The bag's odometry frame is the stack's wheel-odometry frame (ODOM_FRAME, which the
    recording's /tf names too), or the one given, on /odom and on both /tf transforms."""
    odom, selected = read_tum(run / "odom.tum"), read_tum(run / "selected.tum")
    store = get_typestore(Stores.ROS2_HUMBLE)
    for name, frame in (("default", ODOM_FRAME), ("named", "chair1/odom")):
        kwargs = {} if name == "default" else {"odom_frame": frame}
        write_bag(tmp_path / name, odometry=odom, selected=selected, **kwargs)
        parents: set[tuple[str, str]] = set()
        with Reader(tmp_path / name) as reader:
            for connection, _, raw in reader.messages():
                msg = store.deserialize_cdr(raw, connection.msgtype)
                if connection.topic == "/odom":
                    parents.add((msg.header.frame_id, msg.child_frame_id))
                elif connection.topic == "/tf":
                    (tf,) = msg.transforms
                    parents.add((tf.header.frame_id, tf.child_frame_id))
        assert parents == {(frame, "base_link"), ("map", frame)}
    with pytest.raises(InputError, match="unknown storage"):
        write_bag(tmp_path / "x", odometry=odom, storage="db3")


def test_export_bag_refuses_an_existing_folder_and_nothing_to_write(
    run: Path, tmp_path: Path
) -> None:
    with pytest.raises(InputError, match="already exists"):
        write_bag(tmp_path, odometry=read_tum(run / "odom.tum"))
    with pytest.raises(InputError, match="nothing to export"):
        write_bag(tmp_path / "new")


@pytest.mark.parametrize(
    ("first_s", "name"), [(2**31 - 0.5, "odometry"), (-2.0, "odometry"), (2**31 + 10.0, "map1")]
)
def test_export_bag_refuses_stamps_a_ros_header_cannot_hold(
    run: Path, tmp_path: Path, first_s: float, name: str
) -> None:
    odom = read_tum(run / "odom.tum")
    shifted = type(odom)(odom.stamps_ns - odom.stamps_ns[0] + int(first_s * 1e9), odom.rows)
    trajectories = {"odometry": shifted} if name == "odometry" else {"poses": {name: shifted}}
    out = tmp_path / "bag"
    with pytest.raises(InputError, match="2038-01-19T03:14:07Z") as raised:
        write_bag(out, **trajectories)  # type: ignore[arg-type]
    assert raised.value.source == f"trajectory {name!r}" and raised.value.field == "stamp"
    first, last = int(shifted.stamps_ns[0]), int(shifted.stamps_ns[-1])
    offending = first if not 0 <= first <= ROS_STAMP_MAX_NS else last  # the ends, in order
    assert f"{offending} ns" in str(raised.value)
    assert not out.exists()  # refused before the bag folder is made
