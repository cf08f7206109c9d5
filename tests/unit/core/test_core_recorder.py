"""MCAP recording: the file opens with the mcap reader and holds the expected channels, dated
in the wall-clock time base, with non-decreasing log times, JSON Schemas and the scene."""

from __future__ import annotations

import json
from pathlib import Path

import can
import jsonschema
import numpy as np
from mcap.reader import make_reader

from robotstack.clock import ManualClock
from robotstack.estimate import PoseEstimate, Status
from robotstack.geometry import Pose2D
from robotstack.runtime.recorder import McapRecorder
from robotstack.runtime.records import (
    CanFrameRecord,
    CommandRecord,
    DiagnosticRecord,
    EstimateRecord,
    ImageRecord,
    MapScene,
    RunInfoRecord,
    SceneRecord,
    SelectionRecord,
    TransformsRecord,
)
from robotstack.stereo import StereoCalibration, StereoFrame

CALIB = StereoCalibration(width=64, height=48, fx=50.0, fy=50.0, cx=32.0, cy=24.0, baseline_m=0.12)
STACK_START_NS = 1_000_000_000
WALL_START_NS = 1_765_000_000_000_000_000  # December 2025


def _read(path: Path) -> list[tuple[str, str, str, int, bytes]]:
    with path.open("rb") as handle:
        reader = make_reader(handle)
        rows = [
            (
                channel.topic,
                schema.name if schema is not None else "",
                schema.encoding if schema is not None else "",
                message.log_time,
                message.data,
            )
            for schema, channel, message in reader.iter_messages(log_time_order=False)
        ]
    return rows


def _record_run(path: Path) -> McapRecorder:
    clock = ManualClock(STACK_START_NS)
    rec = McapRecorder(path, clock=clock, wall_clock=ManualClock(WALL_START_NS), image_every=2)
    rng = np.random.default_rng(0)
    for i in range(6):
        stamp = clock.now_ns()
        now = clock.advance(30_000_000)  # the step takes the estimates in 30 ms after the frame
        rec.record(
            EstimateRecord(
                now,
                PoseEstimate(
                    stamp, "map1", "map", Status.OK, Pose2D(i * 0.1, 0.0, 0.0), quality=120.0
                ),
            )
        )
        rec.record(EstimateRecord(now, PoseEstimate.lost(stamp, "map2", "map", "no inliers")))
        rec.record(
            TransformsRecord(now, stamp, "map", Pose2D(0.01, 0.0, 0.0), Pose2D(i * 0.1, 0.0, 0.0))
        )
        rec.record(
            SelectionRecord(
                now,
                stamp,
                {
                    "status": "selected",
                    "selected": "map1",
                    "valid": ["map1"],
                    "v": {"map1": 0.01, "map2": float("nan")},
                },
            )
        )
        image = rng.integers(0, 255, (48, 64), dtype=np.uint8)
        rec.record(ImageRecord(now, StereoFrame(stamp, image, image, CALIB, i)))
        rec.record(CommandRecord(now, (0.5, 0.1), (0.4, 0.05)))
        frame = can.Message(arbitration_id=0x100, data=bytes([1, 2, 3]), is_rx=True)
        # a received frame stamped (by the kernel) before the command record above
        rec.record(CanFrameRecord(now, frame, now - 5_000_000, None))
        clock.advance(70_000_000)
    rec.record(DiagnosticRecord(clock.now_ns(), "fault latched: watchdog", True))
    # a record stamped before the one written last (another thread read the clock earlier)
    rec.record(CommandRecord(clock.now_ns() - 1_000_000, (0.0, 0.0), (0.0, 0.0)))
    return rec


def test_mcap_channels_counts_and_schemas(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    rec = _record_run(path)
    rec.close()
    rows = _read(path)
    counts: dict[str, int] = {}
    schemas: dict[str, tuple[str, str]] = {}
    for topic, name, encoding, _, _ in rows:
        counts[topic] = counts.get(topic, 0) + 1
        schemas[topic] = (name, encoding)
    assert counts["/localizer/map1/pose"] == 6
    assert "/localizer/map2/pose" not in counts
    assert counts["/localizer/map2/status"] == 6
    assert counts["/tf"] == 6
    assert counts["/camera/left/compressed"] == 3
    assert counts["/camera/left/calibration"] == 1
    assert counts["/cmd/smoothed"] == 7 and counts["/can/frames"] == 6
    assert counts["/diagnostics"] == 1
    assert schemas["/localizer/map1/pose"] == ("foxglove.PoseInFrame", "protobuf")
    assert schemas["/tf"] == ("foxglove.FrameTransforms", "protobuf")
    # each JSON channel has a JSON Schema of its own that names its fields
    json_schemas = {
        "/localizer/map1/status": ("robotstack.LocalizerStatus", "quality"),
        "/selection": ("robotstack.Selection", "valid"),
        "/cmd/commanded": ("robotstack.VelocityCommand", "omega_rad_s"),
        "/can/frames": ("robotstack.CanFrame", "original_stamp_ns"),
    }
    with path.open("rb") as handle:
        summary = make_reader(handle).get_summary()
    assert summary is not None
    by_topic = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
    for topic, (name, field) in json_schemas.items():
        schema = by_topic[topic]
        assert (schema.name, schema.encoding) == (name, "jsonschema")
        assert field in json.loads(schema.data)["properties"]
    # every JSON payload is valid against its channel's schema
    for topic, _, encoding, _, data in rows:
        if encoding == "jsonschema":
            jsonschema.validate(json.loads(data), json.loads(by_topic[topic].data))
    selection = [json.loads(d) for t, _, _, _, d in rows if t == "/selection"]
    assert selection[0]["v"] == {"map1": 0.01, "map2": None}
    assert selection[0]["stamp_ns"] == STACK_START_NS  # the frame's own stamp, stack clock


def test_log_times_are_wall_clock_based_and_never_decrease(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    rec = _record_run(path)
    rec.close()
    rows = _read(path)
    offset = WALL_START_NS - STACK_START_NS
    assert rec.offset_ns == offset
    log_times = [t for _, _, _, t, _ in rows]
    assert log_times == sorted(log_times)  # in file order
    assert log_times[0] == STACK_START_NS + 30_000_000 + offset  # the first step's intake
    can_times = [t for topic, _, _, t, _ in rows if topic == "/can/frames"]
    assert can_times == sorted(can_times)
    # the estimate is logged when the step took it, its pose message keeps the frame's stamp
    first_status = next(json.loads(d) for t, _, _, _, d in rows if t == "/localizer/map1/status")
    assert first_status["stamp_ns"] == STACK_START_NS
    with path.open("rb") as handle:
        reader = make_reader(handle)
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert metadata["time"]["wall_start_ns"] == str(WALL_START_NS)
    assert metadata["time"]["offset_ns"] == str(offset)
    assert metadata["time"]["start_utc"].startswith("2025-12-06")


def test_scene_is_written_and_run_info_goes_into_metadata(tmp_path: Path) -> None:
    path = tmp_path / "scene.mcap"
    clock = ManualClock(0)
    rec = McapRecorder(path, clock=clock, wall_clock=ManualClock(WALL_START_NS))
    keyframes = np.stack([np.eye(4)] * 3)
    keyframes[:, 0, 3] = [0.0, 1.0, 2.0]
    rec.record(
        RunInfoRecord(
            0,
            {"robotstack": {"version": "1.2.3"}, "maps": {"map1.sha256": "ab" * 32}},
            {"robot-config.json": ("application/json", b"{}")},
        )
    )
    rec.record(
        SceneRecord(
            0,
            map_frame="map",
            T_base_cam=np.eye(4),
            reference_line=np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.5]]),
            maps={"map1": MapScene(keyframes, np.zeros((10, 3)))},
        )
    )
    rec.record(TransformsRecord(10, 10, "map", None, Pose2D(0.0, 0.0, 0.0)))
    rec.close()
    rows = _read(path)
    topics = {t: (n, e) for t, n, e, _, _ in rows}
    assert topics["/tf_static"] == ("foxglove.FrameTransforms", "protobuf")
    assert topics["/scene"] == ("foxglove.SceneUpdate", "protobuf")
    assert topics["/map/map1/keyframes"] == ("foxglove.PosesInFrame", "protobuf")
    assert topics["/map/map1/points"] == ("foxglove.PointCloud", "protobuf")
    tf = next(d for t, _, _, _, d in rows if t == "/tf")
    assert b"map" in tf and b"odom" in tf  # map→odom (identity) before any selection
    points = next(d for t, _, _, _, d in rows if t == "/map/map1/points")
    assert len(points) >= 10 * 12  # ten float32 x, y, z points
    with path.open("rb") as handle:
        reader = make_reader(handle)
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = {a.name: a.data for a in reader.iter_attachments()}
    assert metadata["robotstack"] == {"version": "1.2.3"}
    assert metadata["maps"] == {"map1.sha256": "ab" * 32}
    assert attachments == {"robot-config.json": b"{}"}


def test_resend_logs_a_latched_message_again(tmp_path: Path) -> None:
    clock = ManualClock(0)
    rec = McapRecorder(tmp_path / "latched.mcap", clock=clock, wall_clock=ManualClock(0))
    image = np.zeros((48, 64), dtype=np.uint8)
    rec.record(ImageRecord(0, StereoFrame(0, image, image, CALIB, 0)))
    rec.record(ImageRecord(1, StereoFrame(1, image, image, CALIB, 1)))
    rec.resend("/camera/left/calibration")  # what the live server does on a subscription
    rec.resend("/camera/left/compressed")  # not latched: nothing
    rec.close()
    rows = _read(tmp_path / "latched.mcap")
    topics = [t for t, _, _, _, _ in rows]
    assert topics.count("/camera/left/calibration") == 2
    assert topics.count("/camera/left/compressed") == 1
