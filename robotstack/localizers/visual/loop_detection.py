"""Loop candidates from the place index with covisibility consistency (ORB-SLAM2's
``LoopClosing::DetectLoop`` and ``KeyFrameDatabase::DetectLoopCandidates``).

Keyframes are fed in driving order. For keyframe ``k``:

1. Threshold: the lowest place score (:meth:`.place.PlaceIndex.keyframe_scores` of ``k``'s
   descriptors) among its covisible keyframes sharing at least ``covisible_min_shared`` points
   (or its best covisible one), and at least ``min_place_score``. A keyframe without covisible
   keyframes has no threshold and detects nothing.
2. Candidates: the older keyframes given, not connected to ``k`` (sharing no point with it),
   scoring at least the threshold. Each one's score is accumulated over its 10 best covisible
   keyframes that are candidates too; of each such group the best-scoring keyframe stands for
   it, and the groups reaching 75 % of the best accumulated score are kept.
3. Consistency: a candidate's group (it and its connected keyframes) is consistent with a group
   of the previous keyframe when they share a keyframe; its consistency is that group's plus
   one (a new group starts at 0). A candidate whose consistency reaches
   ``consistency_keyframes`` (3; 0 returns every candidate) is returned. A keyframe without
   candidates resets the groups.

Geometric verification of the returned candidates is the loop closer's (:mod:`.loop_closer`).
"""

from __future__ import annotations

from collections.abc import Collection

from robotstack.localizers.visual.loop_closing import LoopConfig
from robotstack.localizers.visual.map_store import MapStore
from robotstack.localizers.visual.place import PlaceIndex

#: ORB-SLAM2 keeps the candidate groups scoring 75 % of the best accumulated score.
GROUP_SCORE_RATIO = 0.75
#: Covisible keyframes of a candidate its score is accumulated over.
GROUP_KEYFRAMES = 10


class LoopDetector:
    """Loop candidates of the keyframes of ``store`` (see the module docstring), scored by
    ``index`` (built over ``store``'s points, keyframe ids as its columns)."""

    def __init__(self, store: MapStore, index: PlaceIndex, config: LoopConfig) -> None:
        self._store = store
        self._index = index
        self.config = config
        self._groups: list[tuple[frozenset[int], int]] = []

    def detect(self, kf_id: int, older: Collection[int]) -> list[int]:
        """The consistent loop candidates among ``older`` for keyframe ``kf_id``, best place
        score first (the next keyframe fed is taken to follow this one)."""
        scored = self._scored_candidates(kf_id, older)
        if not scored:
            self._groups = []
            return []
        accumulated: list[tuple[int, int]] = []  # (group score, its best keyframe)
        for j, score in scored.items():
            total, best = score, j
            for n, _ in self._store.covisible(j, GROUP_KEYFRAMES):
                if n in scored:
                    total += scored[n]
                    if scored[n] > scored[best]:
                        best = n
            accumulated.append((total, best))
        top = max(total for total, _ in accumulated)
        kept = {best for total, best in accumulated if total >= GROUP_SCORE_RATIO * top}
        return self._consistent(sorted(kept, key=lambda j: (-scored[j], j)))

    def _scored_candidates(self, kf_id: int, older: Collection[int]) -> dict[int, int]:
        """``{keyframe: place score}`` of the candidates of steps 1-2."""
        c = self.config
        covisible = self._store.covisible(kf_id)
        strong = [k for k, n in covisible if n >= c.covisible_min_shared] or [
            k for k, _ in covisible[:1]
        ]
        if not strong:
            return {}
        scores = self._index.keyframe_scores(self._store.keyframes[kf_id].features.descriptors)
        threshold = max(int(scores[strong].min()), c.min_place_score)
        connected = self._store.shared_counts(kf_id)
        return {
            j: int(scores[j])
            for j in sorted(older)
            if j != kf_id and j not in connected and scores[j] >= threshold
        }

    def _consistent(self, candidates: list[int]) -> list[int]:
        """Step 3: update the groups with ``candidates``; those consistent long enough."""
        current: list[tuple[frozenset[int], int]] = []
        extended: set[int] = set()
        enough: list[int] = []
        for candidate in candidates:
            group = frozenset(self._store.shared_counts(candidate)) | {candidate}
            matched = False
            for g, (previous, consistency) in enumerate(self._groups):
                if not group & previous:
                    continue
                matched = True
                if g not in extended:
                    current.append((group, consistency + 1))
                    extended.add(g)
                if consistency + 1 >= self.config.consistency_keyframes and candidate not in enough:
                    enough.append(candidate)
            if not matched:
                current.append((group, 0))
                if self.config.consistency_keyframes == 0:
                    enough.append(candidate)
        self._groups = current
        return enough
