"""Mapping through lost tracking (submaps, relocalization, merges) on synthetic stereo drives,
and ``map build --submaps`` / ``map info`` through the CLI."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from click.testing import CliRunner, Result
from visual_synthetic import CALIB, arc_trajectory, make_scene, observe, sequence

from robotstack.errors import ConfigError
from robotstack.geometry import Pose2D
from robotstack.localizers.visual.atlas import (
    AtlasConfig,
    AtlasMap,
    build_atlas,
)
from robotstack.localizers.visual.mapfile import load_map, save_map
from robotstack.localizers.visual.mapping import MapperConfig, TrackingLostError, build_map
from robotstack.localizers.visual.model import BuildEvent, StereoFeatures
from robotstack.tum import Trajectory

Drive = tuple[list[StereoFeatures], np.ndarray, list[np.ndarray]]


def _drive(other_place: range, n_frames: int = 60) -> Drive:
    """An arc through the hall, 0.1 m a frame; the frames in ``other_place`` see another hall
    (other points, other descriptors) from the same poses."""
    rng = np.random.default_rng(11)
    scene = make_scene(rng)
    elsewhere = make_scene(np.random.default_rng(99))
    poses = arc_trajectory(n_frames, 0.1, 0.1)
    frames, mount = sequence(scene, poses, rng)
    for i in other_place:
        frames[i] = observe(
            elsewhere, poses[i] @ mount, rng, stamp_ns=frames[i].stamp_ns, sequence=i
        )
    return frames, mount, poses


def _build(frames: list[StereoFeatures], mount: np.ndarray, **kwargs: Any) -> list[AtlasMap]:
    cv2.setRNGSeed(0)
    return build_atlas(frames, calibration=CALIB, T_base_cam=mount, condition="c", **kwargs)


@pytest.fixture(scope="module")
def glimpse() -> tuple[Drive, list[AtlasMap], list[BuildEvent]]:
    """Frames 25-28 see another place; the drive then comes back to the mapped hall."""
    drive = _drive(range(25, 29))
    events: list[BuildEvent] = []
    return drive, _build(drive[0], drive[1], on_event=events.append), events


def test_a_glimpse_elsewhere_gives_one_merged_map(glimpse) -> None:
    (frames, _, poses), maps, events = glimpse
    assert len(maps) == 1
    merged = maps[0]
    assert merged.submaps == (0, 2)  # submap 1 saw the other hall
    kinds = [(e.kind, e.sequence, e.submap, e.other) for e in events]
    assert kinds[:4] == [
        ("lost", 25, 0, -1),
        ("submap", 25, 1, -1),
        ("lost", 29, 1, -1),
        ("relocalized", 29, 2, 0),
    ]
    assert ("submap", 29, 2, -1) in kinds
    merges = [e for e in events if e.kind == "merge"]
    assert [(e.submap, e.other) for e in merges] == [(2, 0)]
    assert "placed consistently" in merges[0].detail and "RMS" in merges[0].detail
    dropped = [e for e in events if e.kind == "dropped"]
    assert [e.submap for e in dropped] == [1]
    assert merged.visual_map.build_events == tuple(events)
    # keyframes of both submaps in driving order, in the first submap's (= the world's) frame
    vm = merged.visual_map
    stamps = [f.stamp_ns for f in frames]
    assert np.all(np.diff(vm.kf_stamps_ns) > 0)
    assert any(stamps.index(int(s)) >= 29 for s in vm.kf_stamps_ns)
    truth = np.array([poses[stamps.index(int(s))][:3, 3] for s in vm.kf_stamps_ns])
    assert np.max(np.linalg.norm(vm.reference_line - truth, axis=1)) < 0.1
    np.testing.assert_allclose(merged.T_map_submap[0], np.eye(4))


def test_the_merged_map_is_a_valid_map_file(glimpse, tmp_path: Path) -> None:
    _, maps, events = glimpse
    vm = maps[0].visual_map
    observed = vm.kp_point[vm.kp_point >= 0]
    np.testing.assert_array_equal(np.bincount(observed, minlength=vm.n_points), vm.pt_n_obs)
    assert len(vm.covisibility) >= vm.n_keyframes - 2  # no edge across submaps: none shared
    save_map(vm, tmp_path / "m.map")
    back = load_map(tmp_path / "m.map")
    assert back.build_events == tuple(events)
    assert back.n_keyframes == vm.n_keyframes


def test_a_drive_that_never_comes_back_gives_two_maps() -> None:
    frames, mount, _ = _drive(range(25, 60))
    events: list[BuildEvent] = []
    maps = _build(frames, mount, on_event=events.append)
    assert [m.submaps for m in maps] == [(1,), (0,)]  # largest first
    assert not [e for e in events if e.kind == "merge"]
    separate = [e for e in events if e.kind == "separate"]
    assert [(e.submap, e.other) for e in separate] == [(0, 1)]
    assert sum(m.visual_map.n_keyframes for m in maps) >= 5


def test_a_build_that_never_loses_track_is_build_maps() -> None:
    frames, mount, _ = _drive(range(0), n_frames=30)
    events: list[BuildEvent] = []
    maps = _build(frames, mount, on_event=events.append)
    cv2.setRNGSeed(0)
    plain = build_map(frames, calibration=CALIB, T_base_cam=mount, condition="c")
    assert events == [] and len(maps) == 1 and maps[0].submaps == (0,)
    merged = maps[0].visual_map
    for name in plain.__dataclass_fields__:
        a, b = getattr(plain, name), getattr(merged, name)
        if isinstance(a, np.ndarray):
            assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True), name
        else:
            assert a == b, name


def test_links_need_agreeing_placements() -> None:
    frames, mount, _ = _drive(range(25, 29))
    events: list[BuildEvent] = []
    maps = _build(
        frames, mount, atlas_config=AtlasConfig(link_placements=50), on_event=events.append
    )
    assert sorted(m.submaps for m in maps) == [(0,), (2,)]  # placed, never enough to merge
    assert [e for e in events if e.kind == "placed"]
    assert not [e for e in events if e.kind == "merge"]


def test_config_is_checked() -> None:
    with pytest.raises(ConfigError, match="link_placements"):
        AtlasConfig(link_placements=0)
    with pytest.raises(ConfigError, match="link_tolerance_m"):
        AtlasConfig(link_tolerance_m=0.0)


# ---------------------------------------------------------------- CLI


@pytest.fixture
def kitti_dir(tmp_path: Path) -> Path:
    """A KITTI-layout folder of two random stereo pairs (enough to open a source)."""
    root = tmp_path / "seq"
    rng = np.random.default_rng(0)
    for eye in ("image_l", "image_r"):
        (root / eye).mkdir(parents=True)
        for i in range(2):
            cv2.imwrite(str(root / eye / f"{i:06d}.png"), rng.integers(0, 256, (48, 64), np.uint8))
    p0, p1 = "50 0 32 0 0 50 24 0 0 0 1 0", "50 0 32 -6 0 50 24 0 0 0 1 0"
    (root / "calib.txt").write_text(f"P0: {p0}\nP1: {p1}\n")
    return root


def _cli_invoke(monkeypatch: pytest.MonkeyPatch, drive: Drive, args: list[str]) -> Result:
    """``map build ARGS`` with the synthetic drive in place of the source's frames."""
    from robotstack.cli import map as map_cli

    frames, mount, _ = drive

    def synthetic(stream: Any, **kwargs: Any) -> list[AtlasMap]:
        list(stream)
        kwargs.update(calibration=CALIB, T_base_cam=mount)
        cv2.setRNGSeed(0)
        return build_atlas(frames, **kwargs)

    monkeypatch.setattr(map_cli, "build_atlas", synthetic)
    return CliRunner().invoke(map_cli.map_group, ["build", *args])


def _cli_build(monkeypatch: pytest.MonkeyPatch, drive: Drive, args: list[str]) -> tuple[int, str]:
    result = _cli_invoke(monkeypatch, drive, args)
    return result.exit_code, result.output


def test_cli_writes_every_map_and_exits_1_when_submaps_remain(
    kitti_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "maps" / "hall.map"
    args = ["--source", f"kitti:{kitti_dir}", "--out", str(out), "--submaps"]
    code, output = _cli_build(monkeypatch, _drive(range(25, 60)), args)
    assert code == 1, output
    assert "[lost] frame 25" in output and "[separate]" in output
    other = tmp_path / "maps" / "hall.submap0.map"
    assert out.is_file() and other.is_file()
    assert "hall.submap0.map: separate map" in output
    assert load_map(out).n_keyframes >= 1 and load_map(other).n_keyframes >= 3
    # a second build refuses to overwrite the submap file without --force
    out.unlink()
    code, output = _cli_build(monkeypatch, _drive(range(25, 60)), args)
    assert code == 2 and "hall.submap0.map exists" in output


def test_cli_merged_build_exits_0_and_map_info_shows_the_events(
    kitti_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from robotstack.cli import map as map_cli

    out = tmp_path / "hall.map"
    frames_tum = tmp_path / "frames.tum"
    args = ["--source", f"kitti:{kitti_dir}", "--out", str(out)]
    code, output = _cli_build(
        monkeypatch, _drive(range(25, 29)), [*args, "--frames-trajectory", str(frames_tum)]
    )
    assert code == 0, output
    assert "[merge] frame" in output and "submaps 0, 2" in output  # submaps by default
    assert "events: lost 2, relocalized 1, submap 2, placed 3, merge 1, dropped 1" in output
    assert not list(tmp_path.glob("hall.submap*"))
    # every frame of the merged submaps, in the map frame: the drive's arc, frames 25-28 left out
    rows = np.loadtxt(frames_tum)
    assert len(rows) == 60 - 4
    info = CliRunner().invoke(map_cli.map_group, ["info", str(out)])
    assert info.exit_code == 0
    assert "[merge]" in info.output and "[dropped]" in info.output
    assert (
        "build events: lost 2, relocalized 1, submap 2, placed 3, merge 1, dropped 1" in info.output
    )
    as_json = CliRunner().invoke(map_cli.map_group, ["info", "--json", str(out)])
    assert '"kind": "merge"' in as_json.output


def _blank(frame: StereoFeatures, keep: int = 20) -> StereoFeatures:
    """The frame with only its first ``keep`` features (a covered lens, a bare wall)."""
    return replace(
        frame,
        keypoints_px=frame.keypoints_px[:keep],
        octaves=frame.octaves[:keep],
        descriptors=frame.descriptors[:keep],
        right_x_px=frame.right_x_px[:keep],
        depth_m=frame.depth_m[:keep],
    )


def test_a_submap_that_never_starts_is_logged() -> None:
    frames, mount, _ = _drive(range(0), n_frames=40)
    frames[25:] = [_blank(f) for f in frames[25:]]
    events: list[BuildEvent] = []
    maps = _build(frames, mount, on_event=events.append)
    assert [m.submaps for m in maps] == [(0,)]
    assert [(e.kind, e.submap) for e in events] == [("lost", 0), ("submap", 1), ("dropped", 1)]
    assert "no frame had enough stereo depth" in events[-1].detail


def test_a_submap_that_starts_late_is_placed_from_its_first_keyframe() -> None:
    frames, mount, poses = _drive(range(0))
    frames[25:29] = [_blank(f) for f in frames[25:29]]  # too little depth to start a map
    events: list[BuildEvent] = []
    maps = _build(frames, mount, on_event=events.append)
    assert [m.submaps for m in maps] == [(0, 1)]
    kinds = [(e.kind, e.sequence) for e in events]
    assert kinds[:2] == [("lost", 25), ("submap", 25)]
    assert ("placed", 29) in kinds and ("merge", 31) in kinds
    vm = maps[0].visual_map
    stamps = [f.stamp_ns for f in frames]
    truth = np.array([poses[stamps.index(int(s))][:3, 3] for s in vm.kf_stamps_ns])
    assert np.max(np.linalg.norm(vm.reference_line - truth, axis=1)) < 0.1


def _odometry(frames: list[StereoFeatures], poses: list[np.ndarray]) -> Trajectory:
    """Perfect planar wheel odometry at the frames' stamps."""
    return Trajectory.from_poses2d(
        [f.stamp_ns for f in frames],
        [Pose2D(T[0, 3], T[1, 3], float(np.arctan2(T[1, 0], T[0, 0]))) for T in poses],
    )


def test_every_odometry_bridge_is_an_event_stored_in_the_map(tmp_path: Path) -> None:
    frames, mount, poses = _drive(range(25, 26))
    events: list[BuildEvent] = []
    maps = _build(
        frames,
        mount,
        odometry=_odometry(frames, poses),
        config=MapperConfig(floor=True),
        on_event=events.append,
    )
    # bridged, so never lost: no submap
    assert [(e.kind, e.sequence, e.submap) for e in events] == [("bridge", 25, 0)]
    assert "bridged by wheel odometry in submap 0, new keyframe" in events[0].detail
    assert [m.submaps for m in maps] == [(0,)]
    save_map(maps[0].visual_map, tmp_path / "m.map")
    assert load_map(tmp_path / "m.map").build_events == tuple(events)


def test_without_new_submaps_a_lost_frame_stops_the_build() -> None:
    frames, mount, _ = _drive(range(25, 29))
    with pytest.raises(TrackingLostError, match="frame 25"):
        _build(frames, mount, atlas_config=AtlasConfig(new_submaps=False))


def test_cli_without_submaps_stops_at_the_lost_frame_and_writes_nothing(
    kitti_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "hall.map"
    args = ["--source", f"kitti:{kitti_dir}", "--out", str(out), "--no-submaps"]
    result = _cli_invoke(monkeypatch, _drive(range(25, 29)), args)
    # robotstack's main() turns the error into its message and exit status 2
    assert isinstance(result.exception, TrackingLostError), result.output
    assert "frame 25" in str(result.exception)
    assert not out.exists() and "[lost]" not in result.output


def test_cli_exits_1_when_the_start_pose_frame_is_not_the_main_maps(
    kitti_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The first two frames see another hall: submap 0 (one keyframe) is dropped and the map
    is submap 1's, in its own frame, not the one --start-pose anchors."""
    out = tmp_path / "hall.map"
    args = ["--source", f"kitti:{kitti_dir}", "--out", str(out)]
    code, output = _cli_build(monkeypatch, _drive(range(0, 2)), args)
    assert code == 0, output
    assert "[dropped]" in output and "submaps 1" in output
    code, output = _cli_build(
        monkeypatch, _drive(range(0, 2)), [*args, "--force", "--start-pose", "1,2,0"]
    )
    assert code == 1, output
    assert "is not in the --start-pose frame" in output
    assert load_map(out).n_keyframes >= 3  # written all the same, and said so
