"""Two-view triangulation (ORB-SLAM2's CreateNewMapPoints) on synthetic geometry: the epipolar
geometry, the linear triangulation and each of its checks (parallax, positive depth,
reprojection scaled by the octave, scale consistency, the stereo fallback), the baseline test
and the epipolar pair matcher."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
from numpy.typing import NDArray
from visual_synthetic import CALIB as SYN_CALIB
from visual_synthetic import N_LEVELS, Scene, arc_trajectory, make_scene, sequence
from visual_synthetic import SCALE as SYN_SCALE

from robotstack.localizers.visual.epipolar_matching import search_for_triangulation
from robotstack.localizers.visual.geometry3d import (
    invert_pose,
    make_pose,
    rotvec_to_matrix,
    transform_points,
)
from robotstack.localizers.visual.local_mapping import LocalMapper
from robotstack.localizers.visual.map_store import Keyframe, MapStore
from robotstack.localizers.visual.mapping import MapperConfig
from robotstack.localizers.visual.matching import HAMMING_LOW, Matches, match_descriptors
from robotstack.localizers.visual.model import StereoFeatures
from robotstack.localizers.visual.triangulation import (
    View,
    epipolar_lines,
    fundamental_matrix,
    median_depth_m,
    triangulate_linear,
    triangulate_pairs,
    wide_enough,
)
from robotstack.stereo import StereoCalibration

CALIB = StereoCalibration(640, 480, 400.0, 400.0, 320.0, 240.0, 0.12)
SCALE = 1.2


def camera(x_m: float, *, yaw_rad: float = 0.0) -> NDArray[np.float64]:
    """``T_map_cam`` of a camera at ``x`` (m, camera x axis) turned by ``yaw`` about its y."""
    return make_pose(rotvec_to_matrix(np.array([0.0, yaw_rad, 0.0])), np.array([x_m, 0.0, 0.0]))


def view_of(
    T_map_cam: NDArray[np.float64],
    xyz_map: NDArray[np.float64],
    *,
    octaves: NDArray[np.integer] | int = 0,
    stereo: bool = False,
    shift_px: NDArray[np.float64] | None = None,
    descriptors: NDArray[np.uint8] | None = None,
) -> View:
    """Exact features of the points seen from ``T_map_cam`` (keypoint i: point i), shifted by
    ``shift_px`` (N, 2); with ``stereo`` every keypoint has its true depth and right x."""
    cam = transform_points(invert_pose(T_map_cam), xyz_map)
    z = cam[:, 2]
    uv = np.column_stack([CALIB.fx * cam[:, 0] / z + CALIB.cx, CALIB.fy * cam[:, 1] / z + CALIB.cy])
    if shift_px is not None:
        uv = uv + shift_px
    n = len(xyz_map)
    right = uv[:, 0] - CALIB.fx * CALIB.baseline_m / z if stereo else np.full(n, np.nan)
    depth = z if stereo else np.full(n, np.nan)
    if descriptors is None:
        descriptors = np.zeros((n, 32), np.uint8)
    features = StereoFeatures(
        stamp_ns=0,
        sequence=0,
        calibration=CALIB,
        keypoints_px=uv.astype(np.float32),
        octaves=np.broadcast_to(np.asarray(octaves, np.int8), (n,)).copy(),
        descriptors=descriptors,
        right_x_px=right.astype(np.float32),
        depth_m=depth.astype(np.float32),
        scale_factor=SCALE,
    )
    return View(features, T_map_cam)


def points_ahead(rng: np.random.Generator, n: int, depth_m: tuple[float, float]) -> np.ndarray:
    z = rng.uniform(*depth_m, n)
    return np.column_stack([rng.uniform(-0.4, 0.4, n) * z, rng.uniform(-0.3, 0.3, n) * z, z])


def all_rows(n: int) -> NDArray[np.intp]:
    return np.arange(n, dtype=np.intp)


def test_fundamental_matrix_holds_for_true_pairs_and_not_for_shifted_ones() -> None:
    rng = np.random.default_rng(1)
    xyz = points_ahead(rng, 50, (3.0, 10.0))
    T1, T2 = camera(0.0), camera(0.8, yaw_rad=0.1)
    v1, v2 = view_of(T1, xyz), view_of(T2, xyz)
    F12 = fundamental_matrix(T1, T2, CALIB, CALIB)
    lines = epipolar_lines(F12, v1.features.keypoints_px)
    uv2 = v2.features.keypoints_px.astype(np.float64)
    on_line = np.abs(np.einsum("ij,ij->i", lines[:, :2], uv2) + lines[:, 2])
    assert np.max(on_line) < 0.01
    # a camera moving sideways has horizontal epipolar lines: 5 px down is 5 px off the line
    F_side = fundamental_matrix(T1, camera(0.8), CALIB, CALIB)
    side = epipolar_lines(F_side, v1.features.keypoints_px)
    down = view_of(camera(0.8), xyz).features.keypoints_px + np.array([0.0, 5.0])
    off = np.abs(np.einsum("ij,ij->i", side[:, :2], down) + side[:, 2])
    np.testing.assert_allclose(off, 5.0, atol=0.5)


def test_linear_triangulation_recovers_the_points() -> None:
    rng = np.random.default_rng(2)
    xyz = points_ahead(rng, 100, (2.0, 20.0))
    T1, T2 = camera(0.0), camera(1.0, yaw_rad=-0.05)
    xn = [
        transform_points(invert_pose(T), xyz)[:, :2] / transform_points(invert_pose(T), xyz)[:, 2:]
        for T in (T1, T2)
    ]
    got = triangulate_linear(invert_pose(T1), invert_pose(T2), xn[0], xn[1])
    np.testing.assert_allclose(got, xyz, atol=1e-6)


def test_good_monocular_pairs_are_kept_at_their_positions() -> None:
    rng = np.random.default_rng(3)
    xyz = points_ahead(rng, 100, (3.0, 12.0))
    v1, v2 = view_of(camera(0.0), xyz), view_of(camera(1.0), xyz)
    tri = triangulate_pairs(v1, all_rows(100), v2, all_rows(100))
    assert tri.ok.all() and not tri.from_stereo.any()
    # float32 keypoints: sub-millimetre at these depths
    np.testing.assert_allclose(tri.xyz_map, xyz, atol=2e-3 * 12.0)


def test_parallax_check_refuses_rays_that_are_nearly_parallel() -> None:
    """Cameras 20 cm apart: points 15 m away (under 0.8° of parallax, cos > 0.9998) are
    refused, the same directions at 5 m (2.3°) kept."""
    rng = np.random.default_rng(4)
    unit = points_ahead(rng, 40, (1.0, 1.0))
    T1, T2 = camera(0.0), camera(0.2)
    rows = all_rows(40)
    far = triangulate_pairs(view_of(T1, 15.0 * unit), rows, view_of(T2, 15.0 * unit), rows)
    assert not far.ok.any()
    near = triangulate_pairs(view_of(T1, 5.0 * unit), rows, view_of(T2, 5.0 * unit), rows)
    assert near.ok.all()


def test_points_behind_either_camera_are_refused() -> None:
    """Pixels of points behind both cameras triangulate exactly (to those points): only the
    depth check refuses them. Points behind the second camera only (it moved past them) too."""
    rng = np.random.default_rng(5)
    behind = points_ahead(rng, 30, (3.0, 8.0)) * [1.0, 1.0, -1.0]
    v1, v2 = view_of(camera(0.0), behind), view_of(camera(1.0), behind)
    tri = triangulate_pairs(v1, all_rows(30), v2, all_rows(30))
    np.testing.assert_allclose(tri.xyz_map, behind, atol=0.05)
    assert not tri.ok.any()
    T_past = make_pose(np.eye(3), np.array([0.0, 0.0, 6.0]))  # 6 m forward
    close = points_ahead(rng, 30, (2.0, 4.0))
    passed = triangulate_pairs(
        view_of(camera(0.0), close), all_rows(30), view_of(T_past, close), all_rows(30)
    )
    assert not passed.ok.any()


def test_reprojection_bound_grows_with_the_octave() -> None:
    """Keypoint 2 moved 6 px off its epipolar line (sideways motion: vertically): the linear
    solution splits about 3 px to each view, 9 px² > 5.991 at octave 0, refused; at octave 3
    (sigma² = 1.2⁶ ≈ 3, bound 17.9 px²) kept. Unshifted, both are kept."""
    rng = np.random.default_rng(6)
    xyz = points_ahead(rng, 40, (4.0, 8.0))
    T1, T2 = camera(0.0), camera(1.0)
    shift = np.tile([0.0, 6.0], (40, 1))
    for octave, expected in ((0, False), (3, True)):
        v1 = view_of(T1, xyz, octaves=octave)
        v2 = view_of(T2, xyz, octaves=octave, shift_px=shift)
        tri = triangulate_pairs(v1, all_rows(40), v2, all_rows(40))
        assert np.all(tri.ok == expected), octave
        exact = triangulate_pairs(v1, all_rows(40), view_of(T2, xyz, octaves=octave), all_rows(40))
        assert exact.ok.all()


def test_stereo_observations_use_the_tighter_three_dof_bound() -> None:
    """A stereo match adds the right image's residual: keypoint 2's right x 4 px off (its
    depth kept) fails 7.8 px² at octave 0, where the same pair without stereo passes."""
    rng = np.random.default_rng(7)
    xyz = points_ahead(rng, 30, (4.0, 8.0))
    T1, T2 = camera(0.0), camera(1.0)
    v2 = view_of(T2, xyz, stereo=True)
    f = v2.features
    bad_right = StereoFeatures(
        stamp_ns=0,
        sequence=0,
        calibration=CALIB,
        keypoints_px=f.keypoints_px,
        octaves=f.octaves,
        descriptors=f.descriptors,
        right_x_px=f.right_x_px + np.float32(4.0),
        depth_m=f.depth_m,
        scale_factor=SCALE,
    )
    rows = all_rows(30)
    assert triangulate_pairs(view_of(T1, xyz), rows, v2, rows).ok.all()
    assert not triangulate_pairs(view_of(T1, xyz), rows, View(bad_right, T2), rows).ok.any()
    # a far stereo match (no trusted depth) is checked in the right image too
    far = dataclasses.replace(bad_right, depth_m=np.full(30, np.nan, np.float32))
    assert not triangulate_pairs(view_of(T1, xyz), rows, View(far, T2), rows).ok.any()
    good_far = dataclasses.replace(far, right_x_px=f.right_x_px)
    assert triangulate_pairs(view_of(T1, xyz), rows, View(good_far, T2), rows).ok.all()


def test_scale_consistency_refuses_octaves_that_disagree_with_the_distances() -> None:
    """Both cameras about equally far from the points: octaves 0 and 0 agree; octaves 0 and 5
    (scale ratio 1.2⁻⁵ = 0.40 against a distance ratio near 1, beyond the factor 1.8) do not,
    though the reprojection passes at that octave."""
    rng = np.random.default_rng(8)
    xyz = points_ahead(rng, 30, (6.0, 9.0))
    T1, T2 = camera(0.0), camera(1.0)
    rows = all_rows(30)
    v1 = view_of(T1, xyz, octaves=0)
    assert triangulate_pairs(v1, rows, view_of(T2, xyz, octaves=0), rows).ok.all()
    assert not triangulate_pairs(v1, rows, view_of(T2, xyz, octaves=5), rows).ok.any()
    # octave 1 against 0 is within the factor: kept
    assert triangulate_pairs(v1, rows, view_of(T2, xyz, octaves=1), rows).ok.all()


def test_stereo_point_replaces_rays_with_less_parallax() -> None:
    """Cameras 10 cm apart (less than the 12 cm stereo baseline) looking at points 3 m away:
    the first keyframe's stereo match has more parallax (2.3° against 1.9°), so the point is
    its stereo point; without stereo the rays are triangulated; at 30 m (0.19°: cos > 0.9998)
    monocular rays are refused while the stereo point is still kept."""
    rng = np.random.default_rng(9)
    xyz = points_ahead(rng, 30, (3.0, 3.0))
    T1, T2 = camera(0.0), camera(0.1)
    rows = all_rows(30)
    with_stereo = triangulate_pairs(view_of(T1, xyz, stereo=True), rows, view_of(T2, xyz), rows)
    assert with_stereo.ok.all() and with_stereo.from_stereo.all()
    np.testing.assert_allclose(with_stereo.xyz_map, xyz, atol=1e-3)
    mono = triangulate_pairs(view_of(T1, xyz), rows, view_of(T2, xyz), rows)
    assert mono.ok.all() and not mono.from_stereo.any()
    far = 10.0 * xyz
    assert not triangulate_pairs(view_of(T1, far), rows, view_of(T2, far), rows).ok.any()
    kept = triangulate_pairs(view_of(T1, far, stereo=True), rows, view_of(T2, far), rows)
    assert kept.ok.all() and kept.from_stereo.all()


def test_pairs_need_a_baseline_wide_for_the_stereo_camera_and_the_scene() -> None:
    T1 = camera(0.0)
    assert not wide_enough(T1, camera(0.1), stereo_baseline_m=0.12, median_depth2_m=5.0)
    assert wide_enough(T1, camera(0.2), stereo_baseline_m=0.12, median_depth2_m=5.0)
    assert not wide_enough(T1, camera(0.2), stereo_baseline_m=0.12, median_depth2_m=50.0)
    assert wide_enough(T1, camera(0.2), stereo_baseline_m=0.12, median_depth2_m=float("nan"))
    xyz = np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 4.0], [0.0, 0.0, 9.0]])
    assert median_depth_m(camera(1.0), xyz + np.array([1.0, 0.0, 0.0])) == 4.0


def test_epipolar_matcher_finds_true_pairs_and_not_twins_off_the_line() -> None:
    """Random descriptors, each point's keypoint in both views; keyframe 2 also holds, for
    each of the first 20 points, a twin keypoint with the same descriptor 20 px off the
    epipolar line (sideways motion: 20 px down). Taken keypoints (not free) never match."""
    rng = np.random.default_rng(10)
    n = 120
    xyz = points_ahead(rng, n, (3.0, 10.0))
    desc = rng.integers(0, 256, (n, 32), dtype=np.uint8)
    T1, T2 = camera(0.0), camera(1.0)
    v1 = view_of(T1, xyz, descriptors=desc)
    twins = np.concatenate([xyz, xyz[:20]])
    shift = np.zeros((n + 20, 2))
    shift[n:, 1] = 20.0
    v2 = view_of(T2, twins, shift_px=shift, descriptors=np.concatenate([desc, desc[:20]]))
    free1 = np.ones(n, bool)
    free1[100:] = False
    rows1, rows2 = search_for_triangulation(v1, free1, v2, np.ones(n + 20, bool))
    assert len(rows1) >= 95
    np.testing.assert_array_equal(rows1, rows2)
    assert np.all(rows1 < 100)
    # the twins alone (their true keypoints taken): off the line, no match
    free2 = np.zeros(n + 20, bool)
    free2[n:] = True
    rows1, _ = search_for_triangulation(v1, free1, v2, free2)
    assert len(rows1) == 0


@dataclasses.dataclass
class _Triangulated:
    """Two stereo keyframes of the synthetic scene 1 m apart, the first one's stereo points seen
    again by the second (``seen``), then triangulated between them (``new``: the points made)."""

    scene: Scene
    store: MapStore
    mapper: LocalMapper
    kf1: Keyframe
    seen: Matches
    new: NDArray[np.intp]
    frames: list[StereoFeatures]
    poses: list[NDArray[np.float64]]
    mount: NDArray[np.float64]


def _triangulated(n_keyframes: int, n_poses: int) -> _Triangulated:
    rng = np.random.default_rng(12)
    scene = make_scene(rng)
    poses = arc_trajectory(n_poses, 1.0, 0.1)
    frames, mount = sequence(scene, poses, rng)
    store = MapStore(n_levels=N_LEVELS)
    store.scale_factor = SYN_SCALE
    config = MapperConfig(triangulation_keyframes=n_keyframes)
    mapper = LocalMapper(store, config, calibration=SYN_CALIB, T_base_cam=mount, floor_z_m=0.0)
    kf0 = store.add_keyframe(frames[0], poses[0] @ mount, None)
    mapper.create_points(kf0, every_stereo_match=True)
    kf1 = store.add_keyframe(frames[1], poses[1] @ mount, None)
    seen = match_descriptors(
        store.points.desc, frames[1].descriptors, max_hamming=HAMMING_LOW, ratio=0.8
    )
    for pid, kp in zip(seen.rows.tolist(), seen.keypoints.tolist(), strict=True):
        store.add_observation(pid, kf1.rank, kp)
    before = len(store.points)
    mapper.triangulate(kf1.rank)
    new = np.arange(before, len(store.points))
    return _Triangulated(scene, store, mapper, kf1, seen, new, frames, poses, mount)


def test_local_mapper_triangulates_points_at_their_scene_positions() -> None:
    """Two keyframes 1 m apart in the synthetic hall, the second observing the first's stereo
    points: keypoints left without a point (beyond 12 m, 100 baselines) are triangulated, each
    new point observed by both keyframes and near the scene point its descriptor comes from;
    with ``triangulation_keyframes=0`` nothing is added."""
    for n_keyframes in (10, 0):  # ORB-SLAM2's 10; 0 (off) is the default
        run = _triangulated(n_keyframes, 2)
        scene, store, kf1, new = run.scene, run.store, run.kf1, run.new
        assert run.mapper.n_triangulated == len(new)
        if n_keyframes == 0:
            assert len(new) == 0
            continue
        # 1 m of mostly forward motion leaves few of them the 1.6° of parallax monocular
        # rays need (the stereo parallax at 35 baselines)
        assert len(new) >= 5
        assert all(set(store.points.obs[p]) == {0, 1} for p in new.tolist())
        source = np.array(
            [
                m.trainIdx
                for m in cv2.BFMatcher(cv2.NORM_HAMMING).match(store.points.desc[new], scene.desc)
            ]
        )
        error = np.linalg.norm(store.points.xyz[new] - scene.xyz[source], axis=1)
        distance = np.linalg.norm(store.points.xyz[new] - kf1.T_map_cam[:3, 3], axis=1)
        # 0.3 px noise, 10-13 m away, 1 m of mostly forward motion (little parallax near the
        # optical axis): a few percent of the distance
        assert np.median(error / distance) < 0.08
        assert np.mean(error / distance < 0.15) > 0.8


def test_local_bundle_adjustment_takes_triangulated_points_from_their_third_keyframe() -> None:
    """Stereo points observed by two keyframes join local BA; the points triangulated between
    those keyframes only once a third keyframe observes them (two monocular views repeat the
    epipolar constraint they were made from)."""
    run = _triangulated(10, 3)
    store, mapper, new = run.store, run.mapper, run.new
    assert len(new) >= 5
    every = np.arange(len(store.points))
    stereo_twice = np.unique(run.seen.rows)
    chosen = mapper.bundle_points(every)
    np.testing.assert_array_equal(chosen, stereo_twice)
    kf2 = store.add_keyframe(run.frames[2], run.poses[2] @ run.mount, None)
    store.add_observation(int(new[0]), kf2.rank, 0)
    chosen = mapper.bundle_points(every)
    np.testing.assert_array_equal(chosen, np.union1d(stereo_twice, new[:1]))


def test_local_mapper_asks_monocular_rays_for_the_parallax_of_a_close_stereo_match() -> None:
    """Two monocular keyframes 1 m apart sharing 30 points at 5 m; their free keypoints at
    20-25 m (2.3-2.9° of parallax) are triangulated, those at 36-40 m (1.2-1.6°: above
    ORB-SLAM2's 1.15°, below the 1.6° of a stereo match at 35 baselines) are not."""
    rng = np.random.default_rng(13)
    anchors = points_ahead(rng, 30, (5.0, 5.0))
    near = points_ahead(rng, 40, (20.0, 25.0))
    far = points_ahead(rng, 40, (36.0, 40.0))
    xyz = np.concatenate([anchors, near, far])
    desc = rng.integers(0, 256, (len(xyz), 32), dtype=np.uint8)
    T1, T2 = camera(0.0), camera(1.0)
    v1, v2 = view_of(T1, xyz, descriptors=desc), view_of(T2, xyz, descriptors=desc)
    parallax = np.degrees(
        np.arccos(
            np.einsum(
                "ij,ij->i",
                (xyz - T1[:3, 3]) / np.linalg.norm(xyz - T1[:3, 3], axis=1)[:, None],
                (xyz - T2[:3, 3]) / np.linalg.norm(xyz - T2[:3, 3], axis=1)[:, None],
            )
        )
    )
    assert np.all((parallax[70:] > 1.15) & (parallax[70:] < 1.63)) and np.all(parallax[30:70] > 2.0)
    store = MapStore(n_levels=8)
    store.scale_factor = SCALE
    config = MapperConfig(triangulation_keyframes=1)
    mapper = LocalMapper(store, config, calibration=CALIB, T_base_cam=np.eye(4), floor_z_m=0.0)
    kf0 = store.add_keyframe(v1.features, T1, None)
    kf1 = store.add_keyframe(v2.features, T2, None)
    shared = np.arange(30)
    ids = store.add_points(kf0, shared, anchors)
    for pid, kp in zip(ids.tolist(), shared.tolist(), strict=True):
        store.add_observation(pid, kf1.rank, kp)
    mapper.triangulate(kf1.rank)
    made = np.flatnonzero(kf1.point_ids[30:] >= 0) + 30
    assert len(made) >= 36 and np.all(made < 70)
