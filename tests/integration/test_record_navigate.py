"""MCAP recordings of short simulated runs open with the ``mcap`` reader and hold the expected
channels and message counts.

- The navigation runtime on a manual clock (control 50 Hz, camera 5 Hz, a tiny office map, the
  Joy Unit simulator on virtual CAN): ``/tf``, each localizer's pose and status, ``/selection``,
  decimated images, calibration, commands, raw CAN frames (both directions) and diagnostics.
- ``robotstack localize --record`` on a few simulated frames: images, calibration, the map's
  pose and status.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path
from typing import Any

import jsonschema
import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from sim_maps import posed_route_map, write_sim_config

from robotstack.cli.localize import localize
from robotstack.clock import ManualClock
from robotstack.runtime import run_description
from robotstack.runtime.assembly import build_runtime
from robotstack.runtime.recorder import McapRecorder
from robotstack.runtime.recorders import FanOutRecorder, TumRecorder
from robotstack.runtime.robot_config import load_robot_config

pytestmark = pytest.mark.slow  # renders and localizes ~35 real frames: ~20-40 s on a busy machine
PERIOD_NS = 20_000_000
CAMERA_EVERY = 10  # control cycles per camera step (5 Hz)
CYCLES = 200  # 4 s of simulated time
IMAGE_EVERY = 5
ROUTE = "quick"
MAP_LENGTH_M = 3.2
WALL_START_NS = 1_765_000_000_000_000_000


@pytest.fixture(scope="module")
def map_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    directory = tmp_path_factory.mktemp("record-map")
    posed_route_map(directory / "map1.map", route_name=ROUTE, length_m=MAP_LENGTH_M)
    return directory


def read_mcap(path: Path) -> tuple[Counter[str], dict[str, str], dict[str, list[Any]]]:
    """Message count and schema name per topic, and the decoded JSON payloads per topic."""
    counts: Counter[str] = Counter()
    schemas: dict[str, str] = {}
    payloads: dict[str, list[Any]] = {}
    with path.open("rb") as handle:
        for schema, channel, message in make_reader(handle).iter_messages(log_time_order=False):
            counts[channel.topic] += 1
            schemas[channel.topic] = schema.name if schema is not None else ""
            if channel.message_encoding == "json":
                payloads.setdefault(channel.topic, []).append(json.loads(message.data))
    return counts, schemas, payloads


def test_navigation_run_records_every_channel(map_dir: Path, tmp_path: Path) -> None:
    clock = ManualClock(10**9)
    cfg = load_robot_config(write_sim_config(map_dir, route=ROUTE, name="record-test"), environ={})
    path = tmp_path / "run.mcap"
    recorder = McapRecorder(
        path, clock=clock, wall_clock=ManualClock(WALL_START_NS), image_every=IMAGE_EVERY
    )
    tum_dir = tmp_path / "tum"
    runtime = build_runtime(cfg, clock, recorder=FanOutRecorder([recorder, TumRecorder(tum_dir)]))
    assert runtime.recording is not None
    line = runtime.navigator.follower.line.points_m
    for described in run_description.describe(cfg, line, clock.now_ns()):
        runtime.recording.record(described)
    driver = runtime.drive.driver
    steps = 0
    try:
        for cycle in range(CYCLES):
            clock.advance(PERIOD_NS)
            runtime.control.step(clock.now_ns())
            if cycle % CAMERA_EVERY == 0 and runtime.localization.step() is not None:
                steps += 1
    finally:
        summary = runtime.close()  # the disable frames go out (and are recorded) before closing
    assert summary.faults == [] and steps == CYCLES // CAMERA_EVERY
    counts, schemas, payloads = read_mcap(path)
    assert counts == Counter(recorder.counts)  # the file holds every message logged

    assert counts["/cmd/commanded"] == counts["/cmd/smoothed"] == runtime.control.cycles == CYCLES
    assert CYCLES - 5 <= counts["/tf"] <= CYCLES  # from the first wheel feedback on
    assert counts["/selection"] == steps
    for name in ("map1", "wheel-odometry"):
        assert counts[f"/localizer/{name}/status"] == steps
        assert schemas[f"/localizer/{name}/pose"] == "foxglove.PoseInFrame"
    map_ok = sum(p["status"] == "ok" for p in payloads["/localizer/map1/status"])
    assert map_ok >= steps - 4 and counts["/localizer/map1/pose"] >= map_ok
    assert counts["/camera/left/compressed"] == math.ceil(steps / IMAGE_EVERY)
    assert counts["/camera/left/calibration"] == 1
    assert schemas["/camera/left/compressed"] == "foxglove.CompressedImage"
    assert schemas["/tf"] == "foxglove.FrameTransforms"

    frames = payloads["/can/frames"]
    directions = Counter(f["direction"] for f in frames)
    assert directions["tx"] == driver.counters.sent >= CYCLES
    assert directions["rx"] == driver.counters.received > CYCLES // 2
    assert all(f["original_stamp_ns"] is not None for f in frames if f["direction"] == "rx")
    selected = [p for p in payloads["/selection"] if p["selected"] == "map1"]
    assert len(selected) >= steps // 2 and selected[-1]["valid"] == ["map1"]
    assert counts["/diagnostics"] >= 2  # the navigator's state changes and the shutdown
    for topic in ("/tf_static", "/scene", "/map/map1/keyframes", "/map/map1/points"):
        assert counts[topic] == 1, topic

    # time and order: wall-clock dated, log times never decrease in the file (CAN frames too)
    with path.open("rb") as handle:
        reader = make_reader(handle)
        log_times = [m.log_time for _, _, m in reader.iter_messages(log_time_order=False)]
        can_times = [
            m.log_time
            for _, _, m in reader.iter_messages(topics=["/can/frames"], log_time_order=False)
        ]
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = {a.name for a in reader.iter_attachments()}
    assert log_times == sorted(log_times) and can_times == sorted(can_times)
    with path.open("rb") as handle:
        summary = make_reader(handle).get_summary()
    assert summary is not None
    schemas_by_topic = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
    for topic, messages in payloads.items():  # every JSON payload valid against its schema
        schema = schemas_by_topic[topic]
        assert schema.encoding == "jsonschema", topic
        for payload in messages:
            jsonschema.validate(payload, json.loads(schema.data))
    assert log_times[0] >= WALL_START_NS
    assert metadata["maps"]["map1"] == str(map_dir / "map1.map")
    assert len(metadata["maps"]["map1.sha256"]) == 64
    assert metadata["robotstack"]["robot"] == "record-test"
    assert "robot-config.json" in attachments

    # what Foxglove's 3D panel needs (the protobuf channels decoded with mcap-protobuf-support):
    # every drawn frame reaches `map` through /tf and /tf_static, the camera through base_link
    parents: dict[str, str] = {}
    drawn: dict[str, str] = {}
    protobuf = [c.topic for c in summary.channels.values() if c.message_encoding == "protobuf"]
    with path.open("rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        for _, channel, _, message in reader.iter_decoded_messages(
            topics=protobuf, log_time_order=False
        ):
            if channel.topic in ("/tf", "/tf_static"):
                parents.update({t.child_frame_id: t.parent_frame_id for t in message.transforms})
            elif channel.topic == "/scene":
                (entity,) = message.entities
                assert entity.id == "reference_line" and len(entity.lines[0].points) == len(line)
                drawn["/scene"] = entity.frame_id
            elif channel.topic == "/map/map1/keyframes":
                assert len(message.poses) >= 2
                drawn[channel.topic] = message.frame_id
            elif channel.topic.startswith(("/camera/", "/map/")):
                drawn[channel.topic] = message.frame_id

    def chain(frame: str) -> list[str]:
        frames = [frame]
        while frames[-1] in parents and len(frames) < 10:
            frames.append(parents[frames[-1]])
        return frames

    assert chain(drawn["/camera/left/compressed"]) == [
        "camera_left_optical",
        "base_link",
        "odom",
        "map",
    ]
    assert drawn["/camera/left/calibration"] == "camera_left_optical"
    assert {chain(frame)[-1] for frame in drawn.values()} == {"map"}
    assert set(drawn) >= {"/scene", "/map/map1/keyframes", "/map/map1/points"}

    # the same run as TUM files (navigate --tum): one pose per OK step, selected at each selection
    assert len((tum_dir / "map1.tum").read_text().splitlines()) == map_ok
    assert len((tum_dir / "selected.tum").read_text().splitlines()) == len(selected)
    odometry_lines = (tum_dir / "wheel-odometry.tum").read_text().splitlines()
    assert steps - 2 <= len(odometry_lines) <= steps


def test_localize_record(map_dir: Path, tmp_path: Path) -> None:
    path = tmp_path / "localize.mcap"
    result = CliRunner().invoke(
        localize,
        [
            *("--map", f"map1={map_dir / 'map1.map'}"),
            *("--source", f"sim:office?condition=1&route={ROUTE}&fps=5"),
            *("--out", str(tmp_path / "out"), "--frames", "0:6", "--record", str(path)),
        ],
        catch_exceptions=False,
    )
    assert result.exit_code == 0, result.output
    counts, schemas, payloads = read_mcap(path)
    assert counts["/localizer/map1/status"] == 6
    localized = len((tmp_path / "out" / "map1.tum").read_text().splitlines())
    assert sum(p["status"] == "ok" for p in payloads["/localizer/map1/status"]) == localized >= 5
    assert counts["/localizer/map1/pose"] >= localized
    assert counts["/camera/left/compressed"] == 2 and counts["/camera/left/calibration"] == 1
    assert schemas["/localizer/map1/pose"] == "foxglove.PoseInFrame"
