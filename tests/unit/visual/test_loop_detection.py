"""Loop detection (ORB-SLAM2's DetectLoop): a candidate is returned only once its group has been
consistent over 3 keyframes after the first, connected keyframes never are, the threshold is the
weakest covisible keyframe's score, and a keyframe without candidates resets the groups. The
place score counts a revisited place although the query's own points are nearer."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse
from visual_synthetic import arc_trajectory, make_scene, sequence

from robotstack.errors import ConfigError
from robotstack.localizers.visual.loop_closing import LoopConfig
from robotstack.localizers.visual.loop_detection import LoopDetector
from robotstack.localizers.visual.map_store import MapStore
from robotstack.localizers.visual.model import StereoFeatures
from robotstack.localizers.visual.place import PlaceIndex


@pytest.fixture(scope="module")
def frames() -> list[StereoFeatures]:
    rng = np.random.default_rng(5)
    return sequence(make_scene(rng), arc_trajectory(10, 0.1, 0.1), rng)[0]


class FixedScores(PlaceIndex):
    """A place index whose scores the test sets (``scores``: one per keyframe id)."""

    def __init__(self, scores: np.ndarray) -> None:
        self.scores = scores

    def keyframe_scores(self, descriptors: np.ndarray, *, k_nearest: int = 8) -> np.ndarray:
        return self.scores


def _two_passes(frames: list[StereoFeatures]) -> MapStore:
    """Keyframes 0-4 (first pass) and 5-9 (second pass), each sharing 20 points with the next
    within its pass, none across."""
    store = MapStore(n_levels=8)
    for k in range(10):
        store.add_keyframe(frames[k], np.eye(4), None)
        if k in (0, 5):
            continue
        kps = np.arange(20 * (k % 5), 20 * (k % 5) + 20)
        ids = store.add_points(store.keyframes[k - 1], kps + 100, np.ones((20, 3)))
        for pid, kp in zip(ids.tolist(), kps.tolist(), strict=True):
            store.add_observation(pid, k, kp)
    return store


def test_a_candidate_needs_three_consistent_keyframes(frames: list[StereoFeatures]) -> None:
    store = _two_passes(frames)
    # old keyframe 2 scores best, its neighbours 1 and 3 next, the second pass's own 30
    scores = np.array([5, 30, 40, 30, 5, 30, 30, 30, 30, 30])
    detector = LoopDetector(store, FixedScores(scores), LoopConfig())
    old = [0, 1, 2, 3, 4]
    assert [detector.detect(k, old) for k in (6, 7, 8)] == [[], [], []]  # consistency 0, 1, 2
    assert detector.detect(9, old) == [2]  # 3
    # a keyframe without candidates (all below the threshold) resets the groups
    detector = LoopDetector(store, FixedScores(scores), LoopConfig())
    for k in (6, 7, 8):
        detector.detect(k, old)
    detector._index = FixedScores(np.where(np.arange(10) < 5, 10, 30))
    assert detector.detect(8, old) == []
    detector._index = FixedScores(scores)
    assert [detector.detect(k, old) for k in (6, 7, 8, 9)] == [[], [], [], [2]]


def test_connected_keyframes_and_the_threshold(frames: list[StereoFeatures]) -> None:
    store = _two_passes(frames)
    # keyframe 7's covisible keyframes are 6 and 8: 8 is never a candidate, however well it
    # scores; with 6 at 45 the old ones (40 at best) stay below the threshold, with 6 at 30 not
    scores = np.array([5, 30, 40, 30, 5, 0, 45, 0, 99, 0])
    detector = LoopDetector(store, FixedScores(scores), LoopConfig(consistency_keyframes=0))
    assert detector.detect(7, [0, 1, 2, 3, 4, 8]) == []
    scores[6] = 30
    assert detector.detect(7, [0, 1, 2, 3, 4, 8]) == [2]
    with pytest.raises(ConfigError, match="consistency_keyframes"):
        LoopConfig(consistency_keyframes=-1)


def test_place_score_counts_a_revisit_behind_the_own_points() -> None:
    """Keyframe 0 and 1 observe points A; keyframe 2 observes B, near-copies of A (a few bits
    off). A query with A's descriptors scores 0 and 1 by its own points and 2 by B's; the
    relocalization votes (look-alike rule) reach only the nearest."""
    rng = np.random.default_rng(1)
    a = rng.integers(0, 256, (300, 32), dtype=np.uint8)
    b = a.copy()
    b[:, :2] ^= 0x11  # 4 bits off
    observers = scipy.sparse.csr_matrix(
        (
            np.ones(900, np.float32),
            (
                np.r_[np.arange(300), np.arange(300), np.arange(300, 600)],
                np.r_[np.zeros(300), np.ones(300), np.full(300, 2)],
            ),
        ),
        shape=(600, 3),
    )
    index = PlaceIndex.of_points(np.vstack([a, b]), observers)
    scores = index.keyframe_scores(a)
    assert scores[0] == scores[1] >= 140 and scores[2] >= 140  # of 150 queries (stride 2)
    assert set(index.voted_points(a).tolist()) <= set(range(300))
