"""Map point culling and redundant keyframe culling (ORB-SLAM2's rules)."""

from __future__ import annotations

import numpy as np
from visual_synthetic import CALIB, arc_trajectory, make_scene, sequence

from robotstack.localizers.visual.culling import recent_points_to_cull, redundant_keyframes
from robotstack.localizers.visual.mapping import Mapper, MapperConfig


def test_points_found_too_rarely_or_seen_too_little_are_culled() -> None:
    cull = recent_points_to_cull(
        found=np.array([10, 1, 5, 5, 5, 0]),
        visible=np.array([10, 10, 5, 5, 5, 0]),
        n_keyframes=np.array([3, 3, 1, 1, 2, 0]),
        keyframes_since_creation=np.array([5, 5, 1, 2, 2, 0]),
    )
    # ok; found 10 %; young single-view (grace); single view after 2 keyframes; ok; unobserved
    np.testing.assert_array_equal(cull, [False, True, False, True, False, True])


def _observers(*kfs_octaves: tuple[int, int]) -> dict[int, int]:
    return dict(kfs_octaves)


def test_keyframe_whose_points_three_others_see_is_redundant() -> None:
    # keyframe 1's ten points are all seen by keyframes 0, 2, 3 at the same scale
    points = {p: _observers((0, 0), (1, 0), (2, 0), (3, 0)) for p in range(10)}
    keyframe_points = {k: [(p, 0) for p in range(10)] for k in (1, 2, 3)}
    assert redundant_keyframes([1], keyframe_points, points) == [1]


def test_keyframe_with_own_points_or_finer_scale_is_kept() -> None:
    # 9 of 10 points shared (90 % is not more than 90 %): kept
    points = {p: _observers((0, 0), (1, 0), (2, 0), (3, 0)) for p in range(9)}
    points[9] = _observers((1, 0))
    keyframe_points = {1: [(p, 0) for p in range(10)]}
    assert redundant_keyframes([1], keyframe_points, points) == []
    # the others see the points only at much coarser scales: they do not count
    coarse = {p: _observers((0, 3), (1, 0), (2, 3), (3, 3)) for p in range(10)}
    assert redundant_keyframes([1], {1: [(p, 0) for p in range(10)]}, coarse) == []


def test_mutually_redundant_keyframes_are_thinned_not_erased() -> None:
    # five keyframes see the same points: removing one leaves the next with fewer observers
    points = {p: _observers(*[(k, 0) for k in range(5)]) for p in range(20)}
    keyframe_points = {k: [(p, 0) for p in range(20)] for k in range(5)}
    removed = redundant_keyframes([1, 2, 3, 4], keyframe_points, points)
    assert removed == [1, 2]  # then 3 and 4 have only 2 other observers left each


def test_mapper_culls_redundant_keyframes_of_a_slow_robot() -> None:
    """Creeping at 1 cm per frame with a keyframe forced every 2 frames: the keyframes see the
    same points as their neighbours, culling removes some, and the map holds only the rest."""
    rng = np.random.default_rng(4)
    scene = make_scene(rng)
    frames, mount = sequence(scene, arc_trajectory(14, 0.01, 0.0), rng)
    config = MapperConfig(max_frames_between_keyframes=2, min_keyframe_distance_m=0.0)
    mapper = Mapper(calibration=CALIB, T_base_cam=mount, condition="c", config=config)
    inserted = sum(mapper.add(f).keyframe for f in frames)
    assert inserted >= 6
    assert mapper.n_culled_keyframes >= 1
    assert mapper.n_keyframes == inserted - mapper.n_culled_keyframes
    visual_map = mapper.finish()
    assert visual_map.n_keyframes == mapper.n_keyframes
    assert len(visual_map.reference_line) == visual_map.n_keyframes
    assert visual_map.kf_stamps_ns[0] == frames[0].stamp_ns  # the first keyframe is never culled
