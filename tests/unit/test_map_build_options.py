"""``robotstack map build`` options, through the CLI, with the mapper replaced by a recorder:
what reaches ``MapperConfig``, ``AtlasConfig`` and ``build_atlas``, the refusals before a
build starts (exit status 2), the log lines and the tracking summary."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from click.testing import CliRunner, Result

from robotstack.cli import map as map_cli
from robotstack.localizers.visual.atlas import AtlasConfig
from robotstack.localizers.visual.mapping import MapperConfig, TrackingLostError, TrackResult
from robotstack.localizers.visual.model import BuildEvent
from robotstack.tum import Trajectory, write_tum


@pytest.fixture
def kitti_dir(tmp_path: Path) -> Path:
    """A KITTI-layout folder of three random 64x48 stereo pairs (enough to open the source)."""
    root = tmp_path / "seq"
    rng = np.random.default_rng(0)
    for eye in ("image_l", "image_r"):
        (root / eye).mkdir(parents=True)
        for i in range(3):
            image = rng.integers(0, 256, (48, 64), dtype=np.uint8)
            cv2.imwrite(str(root / eye / f"{i:06d}.png"), image)
    p0 = "50 0 32 0 0 50 24 0 0 0 1 0"
    p1 = "50 0 32 -6 0 50 24 0 0 0 1 0"
    (root / "calib.txt").write_text(f"P0: {p0}\nP1: {p1}\n")
    return root


class Recorder:
    """Stands in for ``build_atlas``: keeps its arguments, reports ``results`` to ``on_frame``
    and ``events`` to ``on_event``, then stops as the mapper does when it loses track without
    odometry or new submaps."""

    def __init__(self, results: list[TrackResult], events: tuple[BuildEvent, ...] = ()) -> None:
        self.results = results
        self.events = events
        self.kwargs: dict[str, Any] = {}

    def __call__(self, features: object, **kwargs: Any) -> None:
        self.kwargs = kwargs
        for result in self.results:
            kwargs["on_frame"](result, 0)
        for event in self.events:
            kwargs["on_event"](event)
        raise TrackingLostError("tracking lost", source="frame 9")


def _result(sequence: int, method: str, keyframe: bool) -> TrackResult:
    return TrackResult(sequence * 100_000_000, sequence, np.eye(4), 40, method, keyframe)


def _build(args: list[str], monkeypatch: pytest.MonkeyPatch, recorder: Recorder) -> Result:
    monkeypatch.setattr(map_cli, "build_atlas", recorder)
    return CliRunner().invoke(map_cli.map_group, ["build", *args])


def test_floor_loop_closing_and_odometry_reach_the_mapper(
    kitti_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    odom = tmp_path / "odom.tum"
    write_tum(odom, Trajectory(np.array([0, 10**8]), np.tile([0, 0, 0, 0, 0, 0, 1.0], (2, 1))))
    recorder = Recorder([])
    out = tmp_path / "m.map"
    args = ["--source", f"kitti:{kitti_dir}", "--out", str(out), "--odometry", str(odom)]
    result = _build([*args, "--floor", "--loop-closing"], monkeypatch, recorder)
    assert isinstance(result.exception, TrackingLostError)  # the recorder stopped the build
    config = recorder.kwargs["config"]
    assert isinstance(config, MapperConfig)
    assert config.floor and config.loop_closing
    odometry = recorder.kwargs["odometry"]
    assert isinstance(odometry, Trajectory) and list(odometry.stamps_ns) == [0, 10**8]
    assert not out.exists()  # a failed build writes nothing

    assert recorder.kwargs["atlas_config"] == AtlasConfig()  # new submaps by default

    _build([*args, "--no-submaps"], monkeypatch, recorder)
    assert recorder.kwargs["atlas_config"] == AtlasConfig(new_submaps=False)
    assert not recorder.kwargs["config"].floor  # default for kitti: a car on sloped roads
    assert not recorder.kwargs["config"].loop_closing


def test_floor_default_depends_on_the_source() -> None:
    assert map_cli.default_floor("sim:office?condition=2&route=loop")
    assert map_cli.default_floor("zed2:/dev/video0")
    assert not map_cli.default_floor("kitti:DIR")


def test_loop_closing_without_floor_is_a_usage_error(
    kitti_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    recorder = Recorder([])
    out = ["--out", str(tmp_path / "m.map")]
    for extra in (
        ["--source", "sim:office", "--loop-closing", "--no-floor"],
        ["--source", f"kitti:{kitti_dir}", "--loop-closing"],  # floor off by default there
    ):
        result = _build([*extra, *out], monkeypatch, recorder)
        assert result.exit_code == 2, result.output
        assert "--loop-closing needs the floor prior" in result.output
    assert recorder.kwargs == {}  # refused before any build


def test_refuses_existing_outputs_before_the_build(
    kitti_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    recorder = Recorder([])
    existing = tmp_path / "kf.tum"
    existing.write_text("keep me\n")
    source = ["--source", f"kitti:{kitti_dir}"]
    cases = {
        "--trajectory": ["--out", str(tmp_path / "m.map"), "--trajectory", str(existing)],
        "--frames-trajectory": [
            "--out",
            str(tmp_path / "m.map"),
            "--frames-trajectory",
            str(tmp_path / "m.map"),
        ],
        "--out": ["--out", str(existing / "sub" / "m.map")],  # under a file, not a directory
    }
    for option, args in cases.items():
        result = _build([*source, *args], monkeypatch, recorder)
        assert result.exit_code == 2, result.output
        assert option in result.output
    assert recorder.kwargs == {}
    assert existing.read_text() == "keep me\n"
    result = _build([*source, *cases["--trajectory"], "--force"], monkeypatch, recorder)
    assert isinstance(result.exception, TrackingLostError)  # --force lets the build start
    assert existing.read_text() == "keep me\n"  # and a failed build still writes nothing


def test_logs_every_odometry_bridge_and_sums_up_the_methods(
    kitti_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    results = [
        _result(0, "init", False),  # too little depth: waiting for the map to start
        _result(1, "init", True),
        _result(2, "motion", False),
        _result(3, "odometry", True),
        _result(4, "keyframe", False),
        _result(5, "odometry", True),
        _result(6, "motion", False),
        _result(7, "submap", True),  # a method this CLI does not know yet is logged too
    ]
    events = tuple(
        BuildEvent("bridge", r.sequence, r.stamp_ns, 0, -1, "bridged by wheel odometry")
        for r in results
        if r.method == "odometry"
    )
    result = _build(
        ["--source", f"kitti:{kitti_dir}", "--out", str(tmp_path / "m.map")],
        monkeypatch,
        Recorder(results, events),
    )
    # each bridge once: the atlas's event line, no line of the CLI's own
    bridges = [line for line in result.output.splitlines() if "bridged by wheel odometry" in line]
    assert bridges == [f"[bridge] frame {i}: bridged by wheel odometry" for i in (3, 5)]
    assert "frame 7 (0.700 s): not tracked by vision: placed by 'submap'" in result.output
    assert (
        "tracking: init 1, motion 2, last-keyframe fallback 1, odometry (bridges) 2, waiting 1, "
        "submap 1; 4 keyframes inserted, 0 culled"
    ) in result.output
