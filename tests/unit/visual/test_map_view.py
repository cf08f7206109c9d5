"""The loaded map as the tracker reads it: votes, covisibility and points match the map's
arrays."""

from __future__ import annotations

import numpy as np
from posed_scene import corridor_map

from robotstack.localizers.visual.map_view import LoadedMapView


def test_votes_covisibility_and_points_follow_the_map() -> None:
    visual_map, _, _ = corridor_map(seed=1)
    view = LoadedMapView(visual_map)
    kf_of_kp = np.repeat(np.arange(visual_map.n_keyframes), np.diff(visual_map.kf_offsets))
    k = visual_map.n_keyframes // 2
    own = np.unique(visual_map.kp_point[kf_of_kp == k])
    own = own[own >= 0]
    assert np.array_equal(np.sort(view.keyframe_point_ids(k)), own)
    seed = own[::3].astype(np.int64)
    votes = view.keyframe_votes(seed)
    for kf in range(visual_map.n_keyframes):
        seen = np.unique(visual_map.kp_point[kf_of_kp == kf])
        assert votes[kf] == np.count_nonzero(np.isin(seed, seen))
    assert votes[k] == len(seed) and not view.keyframe_votes(np.zeros(0, np.int64))
    covisible = view.covisible(k)
    shared = [n for _, n in covisible]
    assert shared == sorted(shared, reverse=True) and len(view.covisible(k, 2)) <= 2
    for other, n in covisible:
        theirs = visual_map.kp_point[kf_of_kp == other]
        assert n == len(np.intersect1d(own, theirs[theirs >= 0]))
    assert view.points.xyz is visual_map.pt_xyz and not view.points.bad.any()
