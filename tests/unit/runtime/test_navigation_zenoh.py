"""``navigate --zenoh``: the runtime's estimates, odometry, selection steps, diagnostics and
status snapshots go out under the robot's keys (a recording fake session stands in for Zenoh)."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import pytest
from navigation_scripted import build, load, run
from rosbags.typesys import Stores, get_typestore

from robotstack.clock import ManualClock
from robotstack.keyspace import KEY_ROOT
from robotstack.runtime.recorder import NullRecorder
from robotstack.runtime.recorders import FanOutRecorder, ZenohRecorder
from robotstack.runtime.records import DiagnosticRecord, Record
from robotstack.runtime.ros2_zenoh import Ros2Publisher
from robotstack.runtime.zenoh_bridge import ZenohBridge


class FakeSession:
    def __init__(self) -> None:
        self.puts: dict[str, list[bytes]] = defaultdict(list)
        self.encodings: dict[str, str | None] = {}
        self.undeclared = 0

    def declare_publisher(self, key: str, encoding: str | None = None) -> Any:
        session = self
        self.encodings[key] = encoding

        class Publisher:
            def put(self, payload: bytes) -> None:
                session.puts[key].append(payload)

            def undeclare(self) -> None:
                session.undeclared += 1

        return Publisher()

    def declare_subscriber(self, key: str, handler: Any) -> Any:
        session = self

        class Subscriber:
            def undeclare(self) -> None:
                session.undeclared += 1

        return Subscriber()


def test_runtime_publishes_under_the_robot_keys(tmp_path: Path) -> None:
    clock = ManualClock(10**9)
    session = FakeSession()
    ros2 = Ros2Publisher(session, namespace="test", stamp_offset_ns=1_766_000_000 * 10**9)
    zenoh_out = ZenohRecorder(ZenohBridge(session, robot="test", clock=clock, ros2=ros2))
    runtime, _ = build(load(tmp_path), clock, recorder=FanOutRecorder([zenoh_out]))
    run(runtime, clock, 60)
    zenoh_out.status(runtime.status())
    runtime.request_stop("signal SIGINT")
    clock.advance(20_000_000)
    runtime.control.step(clock.now_ns())
    runtime.close()
    root = f"{KEY_ROOT}/test"
    assert {f"{root}/localizer/map1/pose", f"{root}/odometry", f"{root}/selection"} <= set(
        session.puts
    )
    last_selection = json.loads(session.puts[f"{root}/selection"][-1])
    assert last_selection["status"] == "selected" and last_selection["valid"] == ["map1", "map2"]
    # both clock domains are kept next to the stack stamps
    assert last_selection["feedback_original_stamp_ns"] is not None
    assert last_selection["frame_original_stamp_ns"] == last_selection["frame_stamp_ns"]
    diagnostics = [json.loads(p)["text"] for p in session.puts[f"{root}/diagnostics"]]
    assert any(text.startswith("following") for text in diagnostics)
    assert diagnostics[-1] == "shutdown: signal SIGINT"
    status = json.loads(session.puts[f"{root}/status"][-1])
    assert status["state"] == "following" and status["selected"] in ("map1", "map2")
    assert session.undeclared >= 4  # publishers and the setpoint subscriber
    assert {session.encodings[k] for k in session.puts if k.startswith(KEY_ROOT)} == {
        "application/json"
    }
    # the same estimates as ROS 2 messages (--zenoh-ros2 bridge)
    store = get_typestore(Stores.ROS2_HUMBLE)
    odom = store.deserialize_cdr(session.puts["test/odom"][-1], "nav_msgs/msg/Odometry")
    last_odometry = json.loads(session.puts[f"{root}/odometry"][-1])
    assert odom.pose.pose.position.x == last_odometry["x"]
    assert odom.header.stamp.sec == (last_odometry["stamp_ns"] + 1_766_000_000 * 10**9) // 10**9
    pose_type = "geometry_msgs/msg/PoseWithCovarianceStamped"
    pose = store.deserialize_cdr(session.puts["test/localizer/map1/pose"][-1], pose_type)
    assert (
        pose.header.frame_id == json.loads(session.puts[f"{root}/localizer/map1/pose"][-1])["frame"]
    )
    assert session.encodings["test/tf"] == "application/cdr"

    # map→odom: once per selector step that changed it, stamped with that step's frame
    corrections = [json.loads(p) for p in session.puts[f"{root}/map_to_odom"]]
    selections = [json.loads(p) for p in session.puts[f"{root}/selection"]]
    selected_stamps = [s["frame_stamp_ns"] for s in selections if s["status"] == "selected"]
    stamps = [c["stamp_ns"] for c in corrections]
    assert stamps and stamps == sorted(set(stamps)) and set(stamps) <= set(selected_stamps)
    assert len(stamps) >= len(selected_stamps) - 1  # the step of the last cycle may be pending
    assert {(c["frame"], c["child_frame"]) for c in corrections} == {(pose.header.frame_id, "odom")}
    tf_type = "tf2_msgs/msg/TFMessage"
    ros_corrections = [
        t
        for payload in session.puts["test/tf"]
        for t in store.deserialize_cdr(payload, tf_type).transforms
        if t.child_frame_id == "odom"
    ]
    assert [
        t.header.stamp.sec * 10**9 + t.header.stamp.nanosec - 1_766_000_000 * 10**9
        for t in ros_corrections
    ] == stamps
    assert ros_corrections[-1].header.frame_id == corrections[-1]["frame"]
    assert ros_corrections[-1].transform.translation.x == corrections[-1]["x"]


def test_fan_out_hands_records_past_a_failing_recorder() -> None:
    class Failing(NullRecorder):
        def record(self, record: Record) -> None:
            raise ConnectionError("zenoh put failed")

    class Keeping(NullRecorder):
        def __init__(self) -> None:
            self.records: list[Record] = []

        def record(self, record: Record) -> None:
            self.records.append(record)

    keeping = Keeping()
    record = DiagnosticRecord(5, "following: localized", False)
    with pytest.raises(ConnectionError, match="zenoh put failed"):
        FanOutRecorder([Failing(), keeping]).record(record)
    assert keeping.records == [record]  # the MCAP file behind a failing publisher still gets it
