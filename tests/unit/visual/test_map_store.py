"""The mapper's map store: the covisibility graph it keeps up to date as observations are
added, erased and moved equals a recomputation from the observations (counts and the order of
equal counts), by hand and after a whole mapping run with point culling, fusion and keyframe
culling; after that run the spanning tree spans the live keyframes, every parent sharing
points with its child."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
from visual_synthetic import CALIB, arc_trajectory, make_scene, sequence

from robotstack.localizers.visual.geometry3d import yaw_pose
from robotstack.localizers.visual.map_store import MapStore
from robotstack.localizers.visual.mapping import Mapper, MapperConfig
from robotstack.localizers.visual.model import StereoFeatures


def _scanned(store: MapStore, kf_id: int) -> Counter[int]:
    """Covisibility of ``kf_id`` recomputed by scanning its keypoints' points' observers."""
    shared: Counter[int] = Counter()
    ids = store.keyframes[kf_id].point_ids
    for pid in ids[ids >= 0].tolist():
        if not store.points.bad[pid]:
            shared.update(store.points.obs[pid].keys())
    shared.pop(kf_id, None)
    return shared


def _check(store: MapStore) -> None:
    for k, kf in enumerate(store.keyframes):
        scan = _scanned(store, k)
        assert store.shared_counts(k) == dict(scan)
        assert store.covisible(k) == scan.most_common()
        assert store.covisible(k, 2) == scan.most_common(2)
        for kp in np.flatnonzero(kf.point_ids >= 0).tolist():
            assert store.points.obs[int(kf.point_ids[kp])][k] == kp
    for pid, obs in enumerate(store.points.obs):
        assert all(store.keyframes[k].point_ids[kp] == pid for k, kp in obs.items())
        assert bool(store.points.bad[pid]) == (not obs)


@pytest.fixture(scope="module")
def frames() -> list[StereoFeatures]:
    rng = np.random.default_rng(5)
    return sequence(make_scene(rng), arc_trajectory(4, 0.1, 0.1), rng)[0]


def test_counts_follow_added_erased_and_replaced_observations(frames: list[StereoFeatures]) -> None:
    store = MapStore(n_levels=8)
    kfs = [store.add_keyframe(f, np.eye(4), None) for f in frames]
    # points 0..3 seen by keyframe 0 at keypoints 0..3
    store.add_points(kfs[0], np.arange(4), np.ones((4, 3)))
    store.add_observation(0, 1, 5)
    store.add_observation(1, 2, 6)
    store.add_observation(2, 1, 7)
    store.add_observation(3, 3, 8)
    store.add_observation(3, 2, 9)
    _check(store)
    # ties (1 shared point each with 2 and 3) keep the scan order: 2 via point 1, 3 via point 3
    assert store.covisible(0) == [(1, 2), (2, 2), (3, 1)]
    store.erase_observation(1, 2)  # now 2 is met first via point 3, after 3
    _check(store)
    assert store.covisible(0) == [(1, 2), (3, 1), (2, 1)]
    store.replace_point(2, 0)  # both seen by keyframes 0 and 1: keyframe 1 keeps point 0's
    _check(store)
    assert store.points.bad[2] and store.keyframes[1].point_ids[7] == -1
    assert store.covisible(0) == [(1, 1), (3, 1), (2, 1)]
    store.erase_keyframe(3)
    _check(store)
    assert store.keyframes[3].bad and store.shared_counts(3) == {}
    store.erase_point(3)
    _check(store)
    assert store.covisible(0) == [(1, 1)] and store.covisible(2) == []


def _check_tree(store: MapStore) -> None:
    live = store.live_keyframe_ids()
    assert store.parent(0) == -1
    for k in live[1:]:
        parent = store.parent(k)
        assert parent in live and k in store.children(parent)
        seen, node = {k}, parent
        while node != -1:  # reaches the root without a cycle
            assert node not in seen
            seen.add(node)
            node = store.parent(node)
    assert sum(len(store.children(k)) for k in live) == len(live) - 1


def test_counts_equal_a_recomputation_after_a_whole_mapping_run() -> None:
    """30 frames of a 2.5 m circle, keyframes every 0.2 m or 2 frames and culled when two other
    keyframes see their points: point culling, fusion (replacing points) and keyframe culling
    all happen."""
    rng = np.random.default_rng(3)
    poses = [yaw_pose(5.0, -2.5, 0.0) @ T for T in arc_trajectory(30, 0.2, 0.4)]
    frames, mount = sequence(make_scene(rng), poses, rng)
    config = MapperConfig(
        min_keyframe_distance_m=0.2, max_frames_between_keyframes=2, redundancy_observers=2
    )
    mapper = Mapper(calibration=CALIB, T_base_cam=mount, condition="c", config=config)
    for f in frames:
        mapper.add(f)
    assert mapper.n_culled_keyframes > 0 and mapper.n_fused > 0 and mapper.n_culled_points > 0
    _check(mapper.store)
    _check_tree(mapper.store)
    store = mapper.store
    assert all(
        store.shared_counts(k).get(store.parent(k), 0) > 0 for k in store.live_keyframe_ids()[1:]
    )
