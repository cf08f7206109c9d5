"""Mapper with the floor prior, wheel odometry and loop closing, on synthetic stereo features:
the map stays level on the floor, a frame vision cannot place is bridged by odometry (and
tracking resumes after it), and a closed loop is detected and closed."""

from __future__ import annotations

import numpy as np
import pytest
from visual_synthetic import CALIB, arc_trajectory, make_scene, sequence

from robotstack.errors import ConfigError
from robotstack.geometry import Pose2D
from robotstack.localizers.visual.geometry3d import invert_pose, yaw_pose
from robotstack.localizers.visual.loop_closing import LoopConfig
from robotstack.localizers.visual.mapping import (
    Mapper,
    MapperConfig,
    TrackingLostError,
    TrackResult,
    build_map,
)
from robotstack.tum import Trajectory


def _odometry(stamps: list[int], poses: list[np.ndarray], scale: float = 1.0) -> Trajectory:
    return Trajectory.from_poses2d(
        stamps,
        [
            Pose2D(scale * T[0, 3], scale * T[1, 3], float(np.arctan2(T[1, 0], T[0, 0])))
            for T in poses
        ],
    )


@pytest.fixture(scope="module")
def drive():
    """30 frames, 0.1 m apart, turning 0.1 rad/m; and a frame of another place."""
    rng = np.random.default_rng(11)
    poses = arc_trajectory(30, 0.1, 0.1)
    frames, mount = sequence(make_scene(rng), poses, rng)
    other = sequence(make_scene(np.random.default_rng(99)), poses[:1], rng)[0][0]
    return frames, mount, poses, other


def test_floor_keeps_every_keyframe_level_at_the_start_height(drive) -> None:
    frames, mount, poses, _ = drive
    config = MapperConfig(floor=True)
    visual_map = build_map(
        frames, calibration=CALIB, T_base_cam=mount, condition="c", config=config
    )
    T_base = visual_map.kf_T_map_cam @ invert_pose(mount)
    np.testing.assert_allclose(T_base[:, 2, 3], 0.0, atol=2e-3)  # z of base_link (prior: 5 mm)
    np.testing.assert_allclose(T_base[:, 2, 2], 1.0, atol=1e-5)  # its z axis is the map's
    stamps = [f.stamp_ns for f in frames]
    idx = [stamps.index(int(s)) for s in visual_map.kf_stamps_ns]
    truth = np.array([poses[i][:3, 3] for i in idx])
    assert np.max(np.linalg.norm(visual_map.reference_line - truth, axis=1)) < 0.05


def test_odometry_bridges_a_frame_vision_cannot_place(drive) -> None:
    """Frame 10 shows another place: with odometry it is placed by the odometry's prediction
    and becomes a keyframe, and the next frames are tracked by vision again; without odometry
    the mapper stops there."""
    frames, mount, poses, other = drive
    other = type(other)(**{**other.__dict__, "stamp_ns": frames[10].stamp_ns, "sequence": 10})
    stream = [*frames[:10], other, *frames[11:]]
    odom = _odometry([f.stamp_ns for f in frames], poses)
    results: list[TrackResult] = []
    build_map(
        stream,
        calibration=CALIB,
        T_base_cam=mount,
        condition="c",
        odometry=odom,
        config=MapperConfig(floor=True),
        on_frame=results.append,
    )
    assert results[10].method == "odometry" and results[10].keyframe
    assert {r.method for r in results[11:]} <= {"motion", "keyframe"}
    for r in results[10:]:
        T_map_base = r.T_map_cam @ invert_pose(mount)
        assert np.linalg.norm(T_map_base[:3, 3] - poses[r.sequence][:3, 3]) < 0.05
    mapper = Mapper(calibration=CALIB, T_base_cam=mount, condition="c")
    for f in frames[:10]:
        mapper.add(f)
    with pytest.raises(TrackingLostError, match="frame 10"):
        mapper.add(other)


def test_odometry_factor_limits_the_error_of_a_wrong_scale(drive) -> None:
    """Odometry 10 % too long pulls the map by less than half of its error."""
    frames, mount, poses, _ = drive
    odom = _odometry([f.stamp_ns for f in frames], poses, scale=1.1)
    visual_map = build_map(
        frames,
        calibration=CALIB,
        T_base_cam=mount,
        condition="c",
        odometry=odom,
        config=MapperConfig(floor=True),
    )
    end = visual_map.reference_line[-1]
    truth = poses[[f.stamp_ns for f in frames].index(int(visual_map.kf_stamps_ns[-1]))][:3, 3]
    # odometry alone would be 10 % of the 2.9 m off (0.29 m); its factor (sigma 1 % of each
    # keyframe step) against the stereo reprojections keeps less than half of that
    assert np.linalg.norm(end - truth) < 0.5 * 0.1 * np.linalg.norm(truth - poses[0][:3, 3])


def test_a_closed_loop_is_detected_and_closed() -> None:
    """A circle of 2.5 m radius in the hall, driven once and a quarter: the keyframes of the
    second pass are placed against the first pass's points."""
    rng = np.random.default_rng(3)
    start = yaw_pose(5.0, -2.5, 0.0)
    poses = [start @ T for T in arc_trajectory(100, 0.2, 0.4)]
    frames, mount = sequence(make_scene(rng), poses, rng)
    config = MapperConfig(floor=True, loop_closing=True, loop=LoopConfig(min_rank_gap=10))
    mapper = Mapper(
        calibration=CALIB,
        T_base_cam=mount,
        condition="c",
        start_pose=Pose2D(5.0, -2.5, 0.0),
        config=config,
    )
    for f in frames:
        mapper.add(f)
    visual_map = mapper.finish()
    assert mapper.n_loops >= 1
    assert mapper.n_global_ba == 1  # the whole map refined once after the correction
    stamps = [f.stamp_ns for f in frames]
    idx = [stamps.index(int(s)) for s in visual_map.kf_stamps_ns]
    truth = np.array([poses[i][:3, 3] for i in idx])
    error = np.linalg.norm(visual_map.reference_line - truth, axis=1)
    print(f"loop: {mapper.n_loops} edges, keyframe line max {error.max():.4f} m")
    assert error.max() < 0.05


def test_loop_closing_needs_the_floor() -> None:
    with pytest.raises(ConfigError, match="loop closing needs floor"):
        MapperConfig(loop_closing=True)
