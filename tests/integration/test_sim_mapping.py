"""Simulator: maps of one route section under two conditions (sun through open windows, closed
blinds), built by the real front end and mapper, then aligned: the keyframes of the second map
relocalize in the first and the fitted transform is the one between their frames."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robotstack.clock import ManualClock
from robotstack.evaluation import accuracy, to_matrices
from robotstack.geometry import Pose2D
from robotstack.localizers.visual.align import AlignmentConfig, align_map, apply_alignment
from robotstack.localizers.visual.frontend import FrontEnd
from robotstack.localizers.visual.geometry3d import invert_pose, transform_points
from robotstack.localizers.visual.mapping import build_map
from robotstack.localizers.visual.model import StereoFeatures, VisualMap
from robotstack.sources import open_source

pytestmark = pytest.mark.slow  # renders and maps 2 x 80 VGA frames
#: 8 m of the office loop through its first corner, 0.1 m per frame.
SPEC = "sim:office?condition={}&route=loop&speed=1.0&fps=10&start_m=14"
FRAMES = 80


def _features(condition: int) -> tuple[list[StereoFeatures], np.ndarray, np.ndarray]:
    source = open_source(SPEC.format(condition), clock=ManualClock())
    front_end = FrontEnd()
    features = []
    while len(features) < FRAMES and (frame := source.read()) is not None:
        features.append(front_end.extract(frame))
    truth = to_matrices(source.ground_truth)[: len(features)]
    return features, np.asarray(source.T_base_cam), truth


def _build(features, mount, start: Pose2D | None, condition: str) -> VisualMap:
    return build_map(
        features,
        calibration=features[0].calibration,
        T_base_cam=mount,
        condition=condition,
        start_pose=start,
    )


@pytest.fixture(scope="module")
def conditions():
    return {c: _features(c) for c in (1, 2)}


def _start(truth: np.ndarray) -> Pose2D:
    T = truth[0]
    return Pose2D(float(T[0, 3]), float(T[1, 3]), math.atan2(T[1, 0], T[0, 0]))


def test_maps_follow_the_route_in_the_world_frame(conditions) -> None:
    for condition, (features, mount, truth) in conditions.items():
        visual_map = _build(features, mount, _start(truth), str(condition))
        stamps = [f.stamp_ns for f in features]
        idx = [stamps.index(int(s)) for s in visual_map.kf_stamps_ns]
        est = visual_map.kf_T_map_cam @ invert_pose(mount)
        result = accuracy(truth[idx], est, "none")
        print(
            f"\nsim condition {condition}: {visual_map.n_keyframes} keyframes, "
            f"{visual_map.n_points} points, keyframe ATE {result.position_3d_m.rmse:.3f} m "
            f"(max {result.position_3d_m.max:.3f})"
        )
        assert result.position_3d_m.max < 0.11  # measured 0.049-0.060 m


def test_second_condition_aligns_to_the_first(conditions) -> None:
    features1, mount1, truth1 = conditions[1]
    features2, mount2, truth2 = conditions[2]
    reference = _build(features1, mount1, _start(truth1), "1")  # in the world frame
    own_frame = _build(features2, mount2, None, "2")  # in its first keyframe's frame
    stamps = [f.stamp_ns for f in features2]
    idx = [stamps.index(int(s)) for s in own_frame.kf_stamps_ns]
    # what matters to the selector: where the aligned map's keyframes land in the shared frame,
    # along the route (T_align itself is a pose 18 m away, where small yaw errors grow)
    for model in ("se3", "planar"):
        config = AlignmentConfig(model=model)
        result = align_map(own_frame, reference, config=config, source="condition 2")
        aligned = apply_alignment(own_frame, result.T_align, "1")
        placed = accuracy(truth2[idx], aligned.kf_T_map_cam @ invert_pose(mount2), "none")
        print(
            f"\nsim alignment 2 -> 1 ({model}): {result.n_relocalized}/{result.n_keyframes} "
            f"relocalized, {result.n_inliers} inliers, RMS {result.rms_m:.3f} m; aligned "
            f"keyframes vs ground truth: RMSE {placed.position_3d_m.rmse:.3f} m (max "
            f"{placed.position_3d_m.max:.3f}), yaw RMSE {math.degrees(placed.yaw_rad.rmse):.2f} deg"
        )
        assert result.inlier_ratio >= 0.5
        assert placed.position_3d_m.max < 0.14  # measured 0.075 m
        assert math.degrees(placed.yaw_rad.rmse) < 0.6  # measured 0.27-0.31 deg
    # built from the same start pose, the two maps are already aligned: near identity
    same_start = _build(features2, mount2, _start(truth2), "2")
    near = align_map(same_start, reference, source="condition 2")
    line = same_start.reference_line
    moved = np.linalg.norm(transform_points(near.T_align, line) - line, axis=1)
    print(f"same start pose: T_align moves the keyframes by at most {moved.max():.3f} m")
    # measured 0.048 m (T_align's translation is a pose 18 m away: not the figure to test)
    assert moved.max() < 0.09
    assert near.rotation_rad < math.radians(1.5)
