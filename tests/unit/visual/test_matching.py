"""Projection-guided matching: visibility tests, grid radius search, ratio test, uniqueness."""

from __future__ import annotations

import numpy as np

from robotstack.localizers.visual.keypoint_grid import KeypointGrid
from robotstack.localizers.visual.matching import (
    best_unique,
    match_by_projection,
    predict_octave,
    project,
    visible_points,
)
from robotstack.localizers.visual.model import StereoFeatures
from robotstack.stereo import StereoCalibration

CALIB = StereoCalibration(640, 480, 400.0, 400.0, 320.0, 240.0, 0.12)


def random_descriptors(n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, 32), dtype=np.uint8)


def features_at(px: np.ndarray, desc: np.ndarray, octaves: np.ndarray) -> StereoFeatures:
    n = len(px)
    return StereoFeatures(
        stamp_ns=0,
        sequence=0,
        calibration=CALIB,
        keypoints_px=px.astype(np.float32),
        octaves=octaves.astype(np.int8),
        descriptors=desc,
        right_x_px=np.full(n, np.nan, np.float32),
        depth_m=np.full(n, np.nan, np.float32),
        scale_factor=1.2,
    )


def test_project_pinhole_and_right_eye() -> None:
    proj = project(np.eye(4), np.array([[0.5, -0.25, 2.0]]), CALIB)
    assert np.allclose(proj.uv_px, [[420.0, 190.0]])
    assert np.allclose(proj.right_u_px, [420.0 - 400.0 * 0.12 / 2.0])
    assert np.allclose(proj.depth_m, [2.0])


def test_predict_octave_from_distance() -> None:
    max_d = np.array([10.0, 10.0, 10.0, 10.0])
    dist = np.array([10.0, 10.0 / 1.2, 10.0 / 1.2**3 * 1.0001, 0.01])
    assert predict_octave(dist, max_d, 1.2, 8).tolist() == [0, 1, 3, 7]


def test_visibility_rejects_behind_outside_far_and_oblique() -> None:
    xyz = np.array(
        [
            [0.0, 0.0, 4.0],  # visible
            [0.0, 0.0, -4.0],  # behind
            [10.0, 0.0, 1.0],  # outside the image
            [0.0, 0.0, 40.0],  # beyond its scale range
            [0.0, 0.0, 4.0],  # seen from the side of its normal
        ]
    )
    normals = np.array([[0, 0, 1.0], [0, 0, -1.0], [1.0, 0, 0], [0, 0, 1.0], [1.0, 0, 0]])
    vis = visible_points(
        np.eye(4),
        xyz,
        normals_map=normals,
        min_distance_m=np.full(5, 1.0),
        max_distance_m=np.full(5, 10.0),
        calibration=CALIB,
        scale_factor=1.2,
        n_levels=8,
    )
    assert vis.index.tolist() == [0]
    assert vis.octave.tolist() == [6]  # 10 m / 4 m = 1.2 ** 5.03 → level 6


def test_grid_finds_exactly_the_keypoints_in_radius() -> None:
    rng = np.random.default_rng(3)
    kp = rng.uniform([0, 0], [640, 480], (800, 2))
    octaves = rng.integers(0, 8, 800)
    grid = KeypointGrid(kp.astype(np.float32), octaves.astype(np.int8), CALIB, cell_px=16)
    queries = rng.uniform([0, 0], [640, 480], (50, 2))
    radius = rng.uniform(2, 40, 50)
    lo = rng.integers(0, 4, 50)
    hi = lo + 2
    q, k = grid.candidates(queries, radius, lo, hi)
    got = set(zip(q.tolist(), k.tolist(), strict=True))
    kp32 = kp.astype(np.float32).astype(np.float64)
    d = np.linalg.norm(kp32[None, :, :] - queries[:, None, :], axis=2)
    want_mask = (d <= radius[:, None]) & (octaves >= lo[:, None]) & (octaves <= hi[:, None])
    want = {(int(i), int(j)) for i, j in zip(*np.nonzero(want_mask), strict=True)}
    assert got == want


def test_match_by_projection_recovers_shifted_points_and_rejects_others() -> None:
    rng = np.random.default_rng(5)
    n = 300
    px = rng.uniform([20, 20], [620, 460], (n, 2))
    desc = random_descriptors(n, 1)
    octaves = rng.integers(0, 4, n)
    frame = features_at(px, desc, octaves)
    grid = KeypointGrid(frame.keypoints_px, frame.octaves, CALIB)
    # map points: the first 200 are the frame's points seen 3 px off with a few flipped bits;
    # the last 100 have unrelated descriptors
    noisy = desc[:200].copy()
    noisy[:, 0] ^= 0b111
    queries = np.vstack([px[:200] + 3.0, rng.uniform([20, 20], [620, 460], (100, 2))])
    q_desc = np.vstack([noisy, random_descriptors(100, 2)])
    q_oct = np.r_[octaves[:200], rng.integers(0, 4, 100)]
    m = match_by_projection(frame, grid, queries, q_desc, radius_px=10.0, predicted_octave=q_oct)
    assert len(m) >= 195
    assert np.all(m.rows < 200)
    assert np.array_equal(m.keypoints, m.rows)
    assert np.all(m.distance == 3)
    # a radius too small to reach finds nothing
    tight = match_by_projection(frame, grid, queries, q_desc, radius_px=2.0)
    assert len(tight) == 0


def test_best_unique_ratio_and_one_point_per_keypoint() -> None:
    query = np.array([0, 0, 1, 1, 2])
    keypoint = np.array([10, 11, 10, 12, 13])
    distance = np.array([20, 22, 10, 60, 30], dtype=np.int32)
    m = best_unique(query, keypoint, distance, max_hamming=50, ratio=0.8)
    # query 0 fails the ratio test (20 vs 22); query 1 takes keypoint 10; query 2 has no rival
    assert sorted(zip(m.rows.tolist(), m.keypoints.tolist(), strict=True)) == [(1, 10), (2, 13)]
    strict = best_unique(query, keypoint, distance, max_hamming=25, ratio=0.8)
    assert strict.rows.tolist() == [1]


def test_best_unique_does_not_depend_on_candidate_order() -> None:
    rng = np.random.default_rng(11)
    pairs = rng.permutation(np.array([(q, k) for q in range(40) for k in range(30)]))[:500]
    distance = rng.integers(0, 8, len(pairs)).astype(np.int32)  # many ties
    first = best_unique(pairs[:, 0], pairs[:, 1], distance, max_hamming=100, ratio=1.0)
    shuffle = rng.permutation(len(pairs))
    again = best_unique(
        pairs[shuffle, 0], pairs[shuffle, 1], distance[shuffle], max_hamming=100, ratio=1.0
    )
    assert len(first) > 0
    assert first.rows.tolist() == again.rows.tolist()
    assert first.keypoints.tolist() == again.keypoints.tolist()


def test_frame_grid_is_built_once_and_searches_like_a_fresh_one() -> None:
    rng = np.random.default_rng(4)
    px = rng.uniform([0, 0], [640, 480], (300, 2))
    frame = features_at(px, random_descriptors(300, 3), rng.integers(0, 8, 300))
    assert frame.grid is frame.grid
    queries = rng.uniform([0, 0], [640, 480], (40, 2))
    radius, lo = np.full(40, 12.0), rng.integers(-1, 7, 40)
    fresh = KeypointGrid(frame.keypoints_px, frame.octaves, CALIB, scale_factor=1.2)
    got = frame.grid.candidates(queries, radius, lo, lo + 1)
    want = fresh.candidates(queries, radius, lo, lo + 1)
    assert sorted(zip(*got, strict=True)) == sorted(zip(*want, strict=True))
    assert len(got[0]) > 0


def test_grid_skips_queries_without_a_finite_position_or_level() -> None:
    px = np.array([[100.0, 100.0], [101.0, 100.0]])
    frame = features_at(px, random_descriptors(2, 5), np.array([0, 7]))
    queries = np.array([[100.0, 100.0], [np.nan, 100.0], [101.0, 100.0]])
    q, k = frame.grid.candidates(queries, np.full(3, 5.0), np.array([0, 0, 8]), np.array([7, 7, 9]))
    assert sorted(zip(q.tolist(), k.tolist(), strict=True)) == [(0, 0), (0, 1)]
