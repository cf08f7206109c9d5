"""Place recognition over a map's keyframes: descriptor voting with an LSH index.

Built when a map is loaded (nothing extra is stored in the map file): every map point's
descriptor goes into an OpenCV FLANN LSH index (multi-probe locality-sensitive hashing over the
256 descriptor bits). Every second descriptor of a query frame is looked up (three nearest
neighbours, Hamming threshold, look-alikes of the nearest kept); each matched point votes for
every keyframe observing it. The keyframes with the most votes, one per neighbourhood of
covisible keyframes, are the relocalization candidates. The 2D-3D correspondences for PnP come
from matching all of the frame's descriptors to the points each candidate observes (a few
hundred: brute force, ratio test), as ORB-SLAM2's ``SearchByBoW`` does for its candidates.

Loop detection (:mod:`.loop_closer`) scores keyframes by appearance instead
(:meth:`PlaceIndex.keyframe_scores`, the role of ORB-SLAM2's bag-of-words score): how many
query descriptors have one of a keyframe's points among their nearest neighbours, without the
look-alike rule, so that a place seen again scores although the query's own points, already in
the map, are nearer still. The mapper builds that index over the map it is building
(:meth:`PlaceIndex.of_points`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import scipy.sparse
from numpy.typing import NDArray

from robotstack.localizers.visual.matching import match_descriptors
from robotstack.localizers.visual.model import VisualMap

#: FLANN's id of the LSH index.
_FLANN_INDEX_LSH = 6


@dataclass(frozen=True)
class PlaceCandidate:
    """A keyframe that may show the query's place: ``keyframe`` index, ``votes`` (matched points
    it observes), and the matches it holds: ``keypoints`` (query rows) and ``points`` (map
    point ids)."""

    keyframe: int
    votes: int
    keypoints: NDArray[np.intp]
    points: NDArray[np.intp]


def point_keyframe_matrix(visual_map: VisualMap) -> scipy.sparse.csr_matrix:
    """Sparse (P, K) 0/1 matrix: which keyframes observe which points."""
    kf_of_kp = np.repeat(np.arange(visual_map.n_keyframes), np.diff(visual_map.kf_offsets))
    seen = visual_map.kp_point >= 0
    data = np.ones(int(seen.sum()), dtype=np.float32)
    matrix = scipy.sparse.csr_matrix(
        (data, (visual_map.kp_point[seen], kf_of_kp[seen])),
        shape=(visual_map.n_points, visual_map.n_keyframes),
    )
    matrix.data[:] = 1.0  # a point seen twice by one keyframe still votes once
    return matrix


class PlaceIndex:
    """LSH index of a map's point descriptors, for keyframe retrieval.

    ``max_hamming``/``ratio``: acceptance of a descriptor match (bits; nearest / other): for
    the votes, every neighbour within ``1 / ratio`` of the nearest; for a candidate's
    correspondences, the nearest below ``ratio`` x the second nearest.
    ``query_stride``: only every n-th query descriptor is looked up (the front end's are spread
    over the image grid, so every second one still covers it).

    Index settings (4 hash tables of 16-bit keys, multi-probe level 1) and the stride of 2
    were measured on the demo's dense office maps (52 000 points, 165 keyframes): see
    docs/visual-map.md ("Speed").
    """

    def __init__(
        self,
        visual_map: VisualMap,
        *,
        max_hamming: int = 64,
        ratio: float = 0.8,
        query_stride: int = 2,
        point_keyframes: scipy.sparse.csr_matrix | None = None,
    ) -> None:
        matrix = (
            point_keyframes if point_keyframes is not None else point_keyframe_matrix(visual_map)
        )
        self._build(visual_map.pt_desc, matrix, max_hamming, ratio, query_stride)

    @classmethod
    def of_points(
        cls,
        descriptors: NDArray[np.uint8],
        point_keyframes: scipy.sparse.csr_matrix,
        *,
        max_hamming: int = 64,
        ratio: float = 0.8,
        query_stride: int = 2,
    ) -> PlaceIndex:
        """The index of points given by their ``descriptors`` (P, 32) and which keyframes observe
        them (``point_keyframes``, (P, K) as :func:`point_keyframe_matrix`); settings as the
        constructor's."""
        index = cls.__new__(cls)
        index._build(descriptors, point_keyframes, max_hamming, ratio, query_stride)
        return index

    def _build(
        self,
        descriptors: NDArray[np.uint8],
        point_keyframes: scipy.sparse.csr_matrix,
        max_hamming: int,
        ratio: float,
        query_stride: int,
    ) -> None:
        self.max_hamming = max_hamming
        self.ratio = ratio
        self.query_stride = query_stride
        self.point_keyframes = point_keyframes
        self._keyframe_points = self.point_keyframes.tocsc()
        self._matcher = cv2.FlannBasedMatcher(
            {
                "algorithm": _FLANN_INDEX_LSH,
                "table_number": 4,
                "key_size": 16,
                "multi_probe_level": 1,
            },
            {"checks": 64},
        )
        self._n_points = len(descriptors)
        self._pt_desc = descriptors
        if self._n_points:
            self._matcher.add([np.ascontiguousarray(descriptors)])
            self._matcher.train()

    def voted_points(self, descriptors: NDArray[np.uint8]) -> NDArray[np.intp]:
        """Map points that every ``query_stride``-th query descriptor votes for.

        Of the three nearest map descriptors of a query, every one within ``max_hamming`` and
        within ``1 / ratio`` of the nearest distance gets the vote: a unique point one, a
        repeated structure all its look-alikes, so that every place it could be gets votes
        (and relocalization can see the ambiguity instead of guessing).
        """
        if self._n_points < 2 or len(descriptors) == 0:
            return np.zeros(0, np.intp)
        queried = np.ascontiguousarray(descriptors[:: self.query_stride])
        points: list[int] = []
        for neighbours in self._matcher.knnMatch(queried, k=3):
            if not neighbours:
                continue
            limit = min(float(self.max_hamming), neighbours[0].distance / self.ratio)
            points.extend(n.trainIdx for n in neighbours if n.distance <= limit)
        return np.asarray(points, dtype=np.intp)

    def keyframe_scores(
        self, descriptors: NDArray[np.uint8], *, k_nearest: int = 8
    ) -> NDArray[np.int64]:
        """(K,) appearance score of every keyframe for a query: the number of every
        ``query_stride``-th query descriptor that has one of the keyframe's points among its
        ``k_nearest`` nearest map descriptors within ``max_hamming`` (no look-alike rule: see
        the module docstring)."""
        n_keyframes = self.point_keyframes.shape[1]
        if self._n_points < 2 or len(descriptors) == 0:
            return np.zeros(n_keyframes, np.int64)
        queried = np.ascontiguousarray(descriptors[:: self.query_stride])
        rows: list[int] = []
        points: list[int] = []
        for row, neighbours in enumerate(self._matcher.knnMatch(queried, k=k_nearest)):
            near = [n.trainIdx for n in neighbours if n.distance <= self.max_hamming]
            rows.extend([row] * len(near))
            points.extend(near)
        hits = scipy.sparse.csr_matrix(
            (np.ones(len(rows), np.float32), (rows, points)), shape=(len(queried), self._n_points)
        )
        per_query = hits @ self.point_keyframes  # (queries, K): neighbours in each keyframe
        return np.asarray(np.diff((per_query > 0).tocsc().indptr), dtype=np.int64)

    def match_keyframe(
        self, descriptors: NDArray[np.uint8], keyframe: int
    ) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """(query rows, map point ids) matched between all query descriptors and the points
        ``keyframe`` observes (brute force over that keyframe's points): nearest within
        ``max_hamming`` and below ``ratio`` x the second nearest, one query row per point."""
        points = self._keyframe_points[:, keyframe].indices.astype(np.intp)
        matches = match_descriptors(
            descriptors, self._pt_desc[points], max_hamming=self.max_hamming, ratio=self.ratio
        )
        return matches.rows, points[matches.keypoints]

    def candidates(
        self,
        descriptors: NDArray[np.uint8],
        *,
        max_candidates: int = 5,
        min_votes: int = 15,
        neighbours: Sequence[NDArray[np.intp]] | None = None,
    ) -> list[PlaceCandidate]:
        """Keyframes by descending votes (at least ``min_votes``, and at least 60 % of the best,
        as ORB-SLAM2 keeps candidates scoring 75 % of the best). With ``neighbours`` (covisible
        keyframes of each keyframe), a keyframe next to a better candidate is skipped: the
        candidates are distinct places."""
        points = self.voted_points(descriptors)
        if len(points) == 0:
            return []
        indicator = np.zeros(self._n_points, dtype=np.float32)
        indicator[points] = 1.0
        votes = np.asarray(self.point_keyframes.T @ indicator).ravel()
        best = float(votes.max(initial=0.0))
        if best < min_votes:
            return []
        order = np.argsort(-votes, kind="stable")
        result: list[PlaceCandidate] = []
        covered: set[int] = set()
        for kf in order:
            if votes[kf] < max(min_votes, 0.6 * best) or len(result) >= max_candidates:
                break
            if int(kf) in covered:
                continue
            if neighbours is not None:
                covered.update(neighbours[int(kf)].tolist())
            keypoints, points = self.match_keyframe(descriptors, int(kf))
            result.append(PlaceCandidate(int(kf), int(votes[kf]), keypoints, points))
        return result
