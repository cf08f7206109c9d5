"""TumRecorder: each localizer's OK poses and the selected pose as TUM files."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from robotstack.estimate import ODOM_FRAME, PoseEstimate, Status
from robotstack.geometry import Pose2D
from robotstack.runtime.recorders import TumRecorder
from robotstack.runtime.records import EstimateRecord, SelectionRecord
from robotstack.tum import read_tum


def test_tum_recorder_writes_ok_poses_and_the_selection(tmp_path: Path) -> None:
    rec = TumRecorder(tmp_path / "out")
    for i in range(5):
        stamp = 1_000_000_000 + i * 200_000_000
        a = PoseEstimate(stamp, "map1", "map", Status.OK, Pose2D(0.1 * i, 0.0, 0.0))
        b = (
            PoseEstimate(stamp, "map2", "map", Status.OK, Pose2D(0.1 * i, 1.0, 0.5))
            if i % 2
            else PoseEstimate.lost(stamp, "map2", "map", "no inliers")
        )
        odom = PoseEstimate(
            stamp - (i % 2) * 200_000_000,
            "wheel-odometry",
            ODOM_FRAME,
            Status.OK,
            Pose2D(0.1 * (i - i % 2), 0.0, 0.0),
        )
        for estimate in (a, b, odom):
            rec.record(EstimateRecord(stamp, estimate))
        selected = "map2" if i == 3 else "map1"
        rec.record(SelectionRecord(stamp, stamp, {"status": "selected", "selected": selected}))
    end = 2_000_000_000
    rec.record(SelectionRecord(end, end, {"status": "no_valid_map", "selected": None}))
    rec.close()
    out = tmp_path / "out"
    assert sorted(p.name for p in out.iterdir()) == [
        "map1.tum",
        "map2.tum",
        "selected.tum",
        "wheel-odometry.tum",
    ]
    assert len(read_tum(out / "map1.tum")) == 5
    assert len(read_tum(out / "map2.tum")) == 2  # the LOST steps are not poses
    assert len(read_tum(out / "wheel-odometry.tum")) == 3  # repeated stamps skipped
    selected = read_tum(out / "selected.tum")
    assert len(selected) == 5
    np.testing.assert_allclose(selected.rows[3, :2], [0.3, 1.0])  # map2's pose at step 3
    np.testing.assert_allclose(selected.rows[4, :2], [0.4, 0.0])
