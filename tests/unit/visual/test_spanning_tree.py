"""The keyframes' spanning tree: parents picked by most shared points when a keyframe's local
mapping is over, children re-attached as ORB-SLAM2's SetBadFlag does when a keyframe is erased,
cycles and erasing the root refused, and the essential graph's edges (the tree over a whole
mapping run with keyframe culling: test_map_store)."""

from __future__ import annotations

import numpy as np
import pytest
from visual_synthetic import arc_trajectory, make_scene, sequence

from robotstack.errors import InputError
from robotstack.localizers.visual.map_store import MapStore
from robotstack.localizers.visual.model import StereoFeatures
from robotstack.localizers.visual.spanning_tree import SpanningTree


@pytest.fixture(scope="module")
def frames() -> list[StereoFeatures]:
    rng = np.random.default_rng(5)
    return sequence(make_scene(rng), arc_trajectory(6, 0.1, 0.1), rng)[0]


def _share(store: MapStore, kf_a: int, kf_b: int, n: int, first_kp: int) -> None:
    """``n`` new points seen by keyframes ``kf_a`` and ``kf_b`` at keypoints ``first_kp``..."""
    kps = np.arange(first_kp, first_kp + n)
    ids = store.add_points(store.keyframes[kf_a], kps, np.ones((n, 3)))
    for pid, kp in zip(ids.tolist(), kps.tolist(), strict=True):
        store.add_observation(pid, kf_b, kp)


def test_parent_is_the_older_keyframe_sharing_most(frames: list[StereoFeatures]) -> None:
    store = MapStore(n_levels=8)
    for k in range(2):
        store.add_keyframe(frames[k], np.eye(4), None)
    _share(store, 0, 1, 3, 20)
    store.add_keyframe(frames[2], np.eye(4), None)  # keyframe 1's local mapping is over
    assert store.parent(1) == 0
    _share(store, 0, 2, 5, 0)
    _share(store, 1, 2, 7, 10)
    # keyframe 2 is still being mapped: its parent is chosen when the tree is read
    assert store.parent(2) == 1 and store.parent(0) == -1
    store.add_keyframe(frames[3], np.eye(4), None)
    store.add_keyframe(frames[4], np.eye(4), None)  # 3 shares nothing: the one before it
    _share(store, 0, 4, 6, 100)
    _share(store, 2, 4, 6, 110)
    assert store.parent(3) == 2
    assert store.parent(4) == 0  # equal counts: the oldest
    assert store.children(0) == {1, 4} and store.children(1) == {2} and store.children(2) == {3}
    # a later stronger link does not move a parent once chosen (ORB-SLAM2: first connection)
    _share(store, 0, 2, 20, 40)
    assert store.parent(2) == 1


def test_erasing_a_keyframe_reattaches_its_children(frames: list[StereoFeatures]) -> None:
    """Keyframe 1 has children 2, 3, 4: 3 links to 0 (its grandparent) most strongly and moves
    there first, then 4 to 3 (a re-attached sibling) and 2, linked to no attached keyframe,
    goes to keyframe 1's parent."""
    store = MapStore(n_levels=8)
    store.add_keyframe(frames[0], np.eye(4), None)
    store.add_keyframe(frames[1], np.eye(4), None)
    _share(store, 0, 1, 30, 0)
    for child, n in ((2, 20), (3, 25), (4, 21)):
        store.add_keyframe(frames[child], np.eye(4), None)
        _share(store, 1, child, n, 40 * child)
    assert store.children(1) == {2, 3, 4}
    _share(store, 0, 3, 8, 300)
    _share(store, 3, 4, 6, 350)
    store.erase_keyframe(1)
    assert store.parent(3) == 0 and store.parent(4) == 3 and store.parent(2) == 0
    assert store.children(0) == {2, 3} and store.children(3) == {4}
    with pytest.raises(InputError, match="first keyframe"):
        store.erase_keyframe(0)


def test_tree_refuses_a_cycle_and_the_root_with_children() -> None:
    tree = SpanningTree()
    for k in range(3):
        tree.add(k)
    tree.set_parent(1, 0)
    tree.set_parent(2, 1)
    with pytest.raises(InputError, match="keyframe 2 lies under 0"):
        tree.set_parent(0, 2)
    with pytest.raises(InputError, match="keyframe 2 lies under 2"):
        tree.set_parent(2, 2)
    with pytest.raises(InputError, match="no parent to take its children"):
        tree.remove(0, lambda _k: {})
    assert tree.edges() == [(1, 0), (2, 1)]


def test_essential_edges_are_tree_and_strong_covisibility(frames: list[StereoFeatures]) -> None:
    store = MapStore(n_levels=8)
    store.add_keyframe(frames[0], np.eye(4), None)
    store.add_keyframe(frames[1], np.eye(4), None)
    _share(store, 0, 1, 12, 0)
    store.add_keyframe(frames[2], np.eye(4), None)
    _share(store, 1, 2, 12, 20)
    _share(store, 0, 2, 10, 40)
    store.add_keyframe(frames[3], np.eye(4), None)
    _share(store, 2, 3, 5, 60)
    _share(store, 0, 3, 2, 80)
    # tree: 1->0, 2->1 (12 > 10), 3->2; covisibility >= 10: (0, 1), (1, 2), (0, 2)
    assert store.essential_edges(10) == [(0, 1), (0, 2), (1, 2), (2, 3)]
    assert store.essential_edges(100) == [(0, 1), (1, 2), (2, 3)]
