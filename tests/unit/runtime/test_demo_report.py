"""The demo's Table II under both protocols: against the simulator's truth and against the
localization in the running condition's own map (paper 000's protocol)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from robotstack.estimate import PoseEstimate, Status
from robotstack.geometry import Pose2D
from robotstack.runtime.demo.report import condition_summary
from robotstack.runtime.demo.session import FrameRecord, RunResult


def _estimate(name: str, pose: Pose2D | None) -> PoseEstimate:
    if pose is None:
        return PoseEstimate.lost(0, name, "map")
    return PoseEstimate(0, name, "map", Status.OK, pose)


def _record(truth_x: float, own_dx: float | None, other_dx: float, selected: str) -> FrameRecord:
    truth = Pose2D(truth_x, 0.0, 0.0)
    own = None if own_dx is None else Pose2D(truth_x + own_dx, 0.0, 0.0)
    other = Pose2D(truth_x + other_dx, 0.0, 0.0)
    chosen = own if selected == "map1" else other
    return FrameRecord(
        stamp_ns=0,
        truth=truth,
        estimates={"map1": _estimate("map1", own), "map2": _estimate("map2", other)},
        trace=SimpleNamespace(selected=selected),  # type: ignore[arg-type]
        selected_pose=chosen,
        odometry=None,
        nav_state="following",
    )


def test_both_protocols_are_reported_and_differ_by_the_own_maps_error() -> None:
    """The own map is 0.1 m off the truth; the other map 0.3 m. Against the truth the selected
    output (the own map, then the other) shows both errors; against the own map (the paper's
    reference) the own map's error vanishes and the other map reads 0.2 m."""
    result = RunResult(
        condition_id=1,
        map_names=("map1", "map2"),
        path_xy=[(0.0, 0.0), (2.0, 0.0)],
        reference_xy=np.array([[0.0, 0.0], [3.0, 0.0]]),
    )
    result.frames = [
        _record(0.0, 0.1, 0.3, "map1"),
        _record(1.0, 0.1, 0.3, "map2"),
        _record(2.0, None, 0.3, "map2"),  # own map LOST: no reference for the paper protocol
    ]
    summary = condition_summary(result)
    assert summary["selected"]["max_m"] == pytest.approx(0.3)
    assert summary["maps"]["map1"]["mean_m"] == pytest.approx(0.1)
    paper = summary["paper_protocol"]
    assert paper["reference"] == "map1"
    assert set(paper["maps"]) == {"map2"}
    assert paper["maps"]["map2"]["count"] == 2
    assert paper["maps"]["map2"]["max_m"] == pytest.approx(0.2)
    assert paper["selected"]["count"] == 2
    assert paper["selected"]["max_m"] == pytest.approx(0.2)
    assert paper["selected"]["mean_m"] == pytest.approx(0.1)
