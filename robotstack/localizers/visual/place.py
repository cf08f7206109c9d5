"""Place recognition over a map's keyframes: descriptor voting with an LSH index.

Built when a map is loaded (nothing extra is stored in the map file): every map point's
descriptor goes into an OpenCV FLANN LSH index (multi-probe locality-sensitive hashing over the
256 descriptor bits). A query frame's descriptors are looked up (two nearest neighbours, Hamming
threshold and ratio test); each matched point votes for every keyframe observing it. The
keyframes with the most votes are the relocalization candidates, and the point matches behind
their votes are the 2D-3D correspondences for PnP.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import scipy.sparse
from numpy.typing import NDArray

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

    ``max_hamming``/``ratio``: acceptance of a descriptor match (bits; best/second).
    """

    def __init__(
        self,
        visual_map: VisualMap,
        *,
        max_hamming: int = 64,
        ratio: float = 0.8,
        point_keyframes: scipy.sparse.csr_matrix | None = None,
    ) -> None:
        self.max_hamming = max_hamming
        self.ratio = ratio
        self.point_keyframes = (
            point_keyframes if point_keyframes is not None else point_keyframe_matrix(visual_map)
        )
        self._keyframe_points = self.point_keyframes.tocsc()
        self._matcher = cv2.FlannBasedMatcher(
            {
                "algorithm": _FLANN_INDEX_LSH,
                "table_number": 8,
                "key_size": 14,
                "multi_probe_level": 1,
            },
            {"checks": 64},
        )
        self._n_points = visual_map.n_points
        if self._n_points:
            self._matcher.add([np.ascontiguousarray(visual_map.pt_desc)])
            self._matcher.train()

    def match(self, descriptors: NDArray[np.uint8]) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """Query rows and map point ids of the accepted descriptor matches (one per point)."""
        if self._n_points < 2 or len(descriptors) == 0:
            return np.zeros(0, np.intp), np.zeros(0, np.intp)
        knn = self._matcher.knnMatch(np.ascontiguousarray(descriptors), k=2)
        rows, points, dists = [], [], []
        for row, pair in enumerate(knn):
            if not pair:
                continue
            best = pair[0]
            second = pair[1].distance if len(pair) > 1 else np.inf
            if best.distance <= self.max_hamming and best.distance < self.ratio * second:
                rows.append(row)
                points.append(best.trainIdx)
                dists.append(best.distance)
        q = np.asarray(rows, dtype=np.intp)
        p = np.asarray(points, dtype=np.intp)
        d = np.asarray(dists, dtype=np.float64)
        order = np.lexsort((d, p))
        q, p = q[order], p[order]
        unique = np.r_[True, p[1:] != p[:-1]][: len(p)]
        return q[unique], p[unique]

    def candidates(
        self, descriptors: NDArray[np.uint8], *, max_candidates: int = 5, min_votes: int = 15
    ) -> list[PlaceCandidate]:
        """Keyframes by descending votes (at least ``min_votes``, and at least 60 % of the best,
        as ORB-SLAM2 keeps candidates scoring 75 % of the best)."""
        rows, points = self.match(descriptors)
        if len(points) == 0:
            return []
        indicator = np.zeros(self._n_points, dtype=np.float32)
        indicator[points] = 1.0
        votes = np.asarray(self.point_keyframes.T @ indicator).ravel()
        best = float(votes.max(initial=0.0))
        if best < min_votes:
            return []
        order = np.argsort(-votes, kind="stable")[:max_candidates]
        result: list[PlaceCandidate] = []
        for kf in order:
            if votes[kf] < max(min_votes, 0.6 * best):
                break
            column = self._keyframe_points[:, int(kf)]
            observed = np.zeros(self._n_points, dtype=bool)
            observed[column.indices] = True
            mine = observed[points]
            result.append(PlaceCandidate(int(kf), int(votes[kf]), rows[mine], points[mine]))
        return result
