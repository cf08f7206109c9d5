"""Mapper on synthetic stereo features: accuracy against the known trajectory, map contents,
start pose, odometry prior and a clear failure when tracking is impossible."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from visual_synthetic import CALIB, SCALE, arc_trajectory, make_scene, sequence

from robotstack.errors import ConfigError, InputError
from robotstack.geometry import Pose2D
from robotstack.localizers.visual.geometry3d import invert_pose, rotation_angle, yaw_pose
from robotstack.localizers.visual.mapping import (
    Mapper,
    MapperConfig,
    TrackingLostError,
    TrackResult,
    build_map,
)
from robotstack.localizers.visual.model import StereoFeatures
from robotstack.tum import Trajectory


@pytest.fixture(scope="module")
def drive() -> tuple[list[StereoFeatures], np.ndarray, list[np.ndarray]]:
    """30 frames, 0.1 m apart, turning 0.1 rad/m (a wheelchair at 1.5 m/s, 15 Hz)."""
    rng = np.random.default_rng(11)
    scene = make_scene(rng)
    poses = arc_trajectory(30, 0.1, 0.1)
    frames, mount = sequence(scene, poses, rng)
    return frames, mount, poses


@pytest.fixture(scope="module")
def built(drive):
    frames, mount, _ = drive
    results: list[TrackResult] = []
    visual_map = build_map(
        frames, calibration=CALIB, T_base_cam=mount, condition="sunny", on_frame=results.append
    )
    return visual_map, results


def test_every_frame_is_tracked_accurately(drive, built) -> None:
    frames, mount, poses = drive
    _, results = built
    assert [r.sequence for r in results] == [f.sequence for f in frames]
    assert results[0].method == "init" and results[0].keyframe
    for r, T_world_base in zip(results, poses, strict=True):
        T_map_base = r.T_map_cam @ invert_pose(mount)
        assert np.linalg.norm(T_map_base[:3, 3] - T_world_base[:3, 3]) < 0.05
        delta = invert_pose(T_map_base) @ T_world_base
        assert rotation_angle(delta[:3, :3]) < np.radians(1.0)
        assert r.n_inliers >= 30


def test_map_holds_keyframes_points_and_reference_line(drive, built) -> None:
    frames, mount, poses = drive
    visual_map, _ = built
    stamps = [f.stamp_ns for f in frames]
    assert 2 <= visual_map.n_keyframes < len(frames)
    assert visual_map.kf_stamps_ns[0] == stamps[0]
    assert np.all(np.diff(visual_map.kf_stamps_ns) > 0)  # driving order
    truth = np.array([poses[stamps.index(int(s))][:3, 3] for s in visual_map.kf_stamps_ns])
    assert np.max(np.linalg.norm(visual_map.reference_line - truth, axis=1)) < 0.05
    np.testing.assert_allclose(visual_map.kf_T_map_cam[0], mount, atol=1e-9)  # map = first base
    # map points: near the scene points they came from, observed, with a scale range
    assert visual_map.n_points > 300
    assert np.all(visual_map.pt_n_obs >= 1)
    assert np.all(visual_map.pt_min_dist_m < visual_map.pt_max_dist_m)
    ratio = visual_map.pt_max_dist_m / visual_map.pt_min_dist_m
    np.testing.assert_allclose(ratio, SCALE**7, rtol=1e-4)
    np.testing.assert_allclose(np.linalg.norm(visual_map.pt_normal, axis=1), 1.0, atol=1e-5)
    observed = visual_map.kp_point[visual_map.kp_point >= 0]
    np.testing.assert_array_equal(
        np.bincount(observed, minlength=visual_map.n_points), visual_map.pt_n_obs
    )
    # covisibility: consecutive keyframes share points
    assert len(visual_map.covisibility) >= visual_map.n_keyframes - 1
    assert np.all(visual_map.covisibility[:, 0] < visual_map.covisibility[:, 1])
    assert visual_map.condition == "sunny"
    np.testing.assert_array_equal(visual_map.T_align, np.eye(4))


def test_map_points_are_at_their_scene_positions(built) -> None:
    visual_map, _ = built
    rng = np.random.default_rng(11)
    scene = make_scene(rng)  # same seed: the same scene
    # every map point's descriptor is one of the scene's (up to the bit flips): find its source
    matches = cv2.BFMatcher(cv2.NORM_HAMMING).match(visual_map.pt_desc, scene.desc)
    source = np.array([m.trainIdx for m in matches])
    assert max(m.distance for m in matches) <= 16
    error = np.linalg.norm(visual_map.pt_xyz - scene.xyz[source], axis=1)
    # close points (within the front end's 4.8 m stereo limit of a keyframe) are placed to the
    # stereo accuracy (0.3 px noise: 4 % of the depth at 4 m); far ones, seeded from a few
    # pixels of disparity, more roughly
    centres = visual_map.kf_T_map_cam[:, :3, 3]
    nearest = np.min(np.linalg.norm(visual_map.pt_xyz[:, None] - centres[None], axis=2), axis=1)
    relative = error / nearest
    close = nearest < 4.8
    assert close.sum() > 200
    assert np.median(relative[close]) < 0.03
    assert np.mean(relative[close] < 0.1) > 0.8
    assert np.median(relative[~close]) < 0.1


def test_start_pose_moves_the_map_frame(drive) -> None:
    frames, mount, poses = drive
    start = Pose2D(2.0, -1.0, 0.5)
    visual_map = build_map(
        frames[:10], calibration=CALIB, T_base_cam=mount, condition="c", start_pose=start
    )
    T_start = yaw_pose(start.x, start.y, start.yaw)
    expected = np.array([(T_start @ poses[i])[:3, 3] for i in range(10)])
    stamps = [f.stamp_ns for f in frames[:10]]
    idx = [stamps.index(int(s)) for s in visual_map.kf_stamps_ns]
    np.testing.assert_allclose(visual_map.reference_line[0], [2.0, -1.0, 0.0], atol=1e-9)
    assert np.max(np.linalg.norm(visual_map.reference_line - expected[idx], axis=1)) < 0.05


def test_odometry_prior_lets_tracking_survive_a_frame_drop(drive) -> None:
    """Frames 10-14 are dropped: constant velocity would predict a 0.1 m step where the chair
    went 0.6 m and turned; the wheel odometry predicts it."""
    frames, mount, poses = drive
    kept = frames[:10] + frames[15:30]
    odom = Trajectory.from_poses2d(
        [f.stamp_ns for f in frames],
        [Pose2D(T[0, 3], T[1, 3], float(np.arctan2(T[1, 0], T[0, 0]))) for T in poses],
    )
    results: list[TrackResult] = []
    config = MapperConfig(motion_radius_px=3.0)  # tight window: the prediction must be good
    build_map(
        kept,
        calibration=CALIB,
        T_base_cam=mount,
        condition="c",
        odometry=odom,
        config=config,
        on_frame=results.append,
    )
    after_gap = results[10]
    assert after_gap.method == "motion"
    truth = poses[15][:3, 3]
    assert np.linalg.norm((after_gap.T_map_cam @ invert_pose(mount))[:3, 3] - truth) < 0.05


def test_wide_baseline_fallback_places_a_frame_after_a_gap_without_odometry(drive) -> None:
    """Frames 10-14 dropped and no odometry: the constant-velocity prediction is 0.5 m short
    and the search window tiny (0.5 px), so the motion model fails; the fallback (descriptor
    matches to the local map, competing pose hypotheses) places the frame."""
    frames, mount, poses = drive
    kept = frames[:10] + frames[15:30]
    results: list[TrackResult] = []
    build_map(
        kept,
        calibration=CALIB,
        T_base_cam=mount,
        condition="c",
        config=MapperConfig(motion_radius_px=0.5),
        on_frame=results.append,
    )
    after_gap = results[10]
    assert after_gap.method == "keyframe"
    for r, truth in zip(results[10:], poses[15:30], strict=True):
        T_map_base = r.T_map_cam @ invert_pose(mount)
        assert np.linalg.norm(T_map_base[:3, 3] - truth[:3, 3]) < 0.05


def test_tracking_loss_is_a_clear_error(drive) -> None:
    frames, mount, _ = drive
    rng = np.random.default_rng(99)
    other = sequence(make_scene(rng), arc_trajectory(2, 0.1, 0.0), rng)[0][1]  # another place
    mapper = Mapper(calibration=CALIB, T_base_cam=mount, condition="c")
    mapper.add(frames[0])
    with pytest.raises(TrackingLostError, match=r"frame 1: tracking lost"):
        mapper.add(other)


def test_bad_inputs_are_refused(drive) -> None:
    _, mount, _ = drive
    with pytest.raises(ConfigError, match="keyframe_tracked_ratio"):
        MapperConfig(keyframe_tracked_ratio=1.5)
    with pytest.raises(InputError, match="T_base_cam"):
        Mapper(calibration=CALIB, T_base_cam=np.ones((4, 4)), condition="c")
    empty = StereoFeatures(
        stamp_ns=0,
        sequence=0,
        calibration=CALIB,
        keypoints_px=np.zeros((0, 2), np.float32),
        octaves=np.zeros(0, np.int8),
        descriptors=np.zeros((0, 32), np.uint8),
        right_x_px=np.zeros(0, np.float32),
        depth_m=np.zeros(0, np.float32),
        scale_factor=SCALE,
    )
    with pytest.raises(InputError, match="no frame had enough stereo depth"):
        build_map([empty], calibration=CALIB, T_base_cam=mount, condition="c")
