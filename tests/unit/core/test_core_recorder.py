"""MCAP recording: the file opens with the mcap reader and holds the expected channels."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from robotstack.estimate import PoseEstimate, Status
from robotstack.geometry import Pose2D
from robotstack.runtime.recorder import McapRecorder
from robotstack.stereo import StereoCalibration, StereoFrame

CALIB = StereoCalibration(width=64, height=48, fx=50.0, fy=50.0, cx=32.0, cy=24.0, baseline_m=0.12)


def test_mcap_channels_and_counts(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    rec = McapRecorder(path, image_every=2)
    rng = np.random.default_rng(0)
    for i in range(6):
        stamp = 1_000_000_000 + i * 100_000_000
        rec.estimate(
            PoseEstimate(stamp, "map1", "map", Status.OK, Pose2D(i * 0.1, 0.0, 0.0), quality=120.0)
        )
        rec.estimate(PoseEstimate.lost(stamp, "map2", "map", "no inliers"))
        rec.transforms(stamp, "map", Pose2D(0.01, 0.0, 0.0), Pose2D(i * 0.1, 0.0, 0.0))
        rec.selection(
            stamp,
            {
                "status": "selected",
                "selected": "map1",
                "valid": ["map1"],
                "v": {"map1": 0.01, "map2": float("nan")},
            },
        )
        image = rng.integers(0, 255, (48, 64), dtype=np.uint8)
        rec.image(StereoFrame(stamp, image, image, CALIB, i))
        rec.command(stamp, (0.5, 0.1), (0.4, 0.05))
        rec.can_frame(stamp, 0x100, bytes([1, 2, 3]), is_extended=False, is_error=False)
    rec.diagnostic(2_000_000_000, "fault latched: watchdog", fault=True)
    rec.close()

    counts: dict[str, int] = {}
    schemas: dict[str, str] = {}
    selection_payloads = []
    with path.open("rb") as handle:
        for schema, channel, message in make_reader(handle).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            schemas[channel.topic] = schema.name if schema is not None else ""
            if channel.topic == "/selection":
                selection_payloads.append(json.loads(message.data))
            assert message.log_time >= 1_000_000_000
    assert counts["/localizer/map1/pose"] == 6
    assert "/localizer/map2/pose" not in counts
    assert counts["/localizer/map2/status"] == 6
    assert counts["/tf"] == 6
    assert counts["/camera/left/compressed"] == 3
    assert counts["/camera/left/calibration"] == 1
    assert counts["/cmd/smoothed"] == 6 and counts["/can/frames"] == 6
    assert counts["/diagnostics"] == 1
    assert schemas["/localizer/map1/pose"] == "foxglove.PoseInFrame"
    assert schemas["/tf"] == "foxglove.FrameTransforms"
    assert selection_payloads[0]["v"] == {"map1": 0.01, "map2": None}
