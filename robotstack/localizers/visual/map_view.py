"""A loaded :class:`~.model.VisualMap` as the tracker (:mod:`.tracking`) reads it in localization
mode: the map points' arrays, which keyframes observe which points, and the covisibility graph,
all read-only.

The mapper's :class:`~.map_store.MapStore` answers the same questions (:class:`TrackingMap`)
from its observation lists while the map grows; this view answers them from sparse matrices
built once when the map is loaded, so that a localizer's per-frame queries are vectorised.

Units: metres (map frame); ids are the map file's point and keyframe indices.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from robotstack.localizers.visual.model import VisualMap
from robotstack.localizers.visual.place import point_keyframe_matrix
from robotstack.localizers.visual.runs import expand_runs


class TrackedPoints(Protocol):
    """Row-aligned map point arrays (row = point id): map-frame position (m), representative
    descriptor, mean viewing direction (unit), scale-invariance distance range (m), bad flag."""

    @property
    def xyz(self) -> NDArray[np.float64]: ...
    @property
    def desc(self) -> NDArray[np.uint8]: ...
    @property
    def normal(self) -> NDArray[np.float64]: ...
    @property
    def min_dist(self) -> NDArray[np.float64]: ...
    @property
    def max_dist(self) -> NDArray[np.float64]: ...
    @property
    def bad(self) -> NDArray[np.bool_]: ...


class TrackingMap(Protocol):
    """What the tracker reads of a map (the mapper's store or a loaded map)."""

    @property
    def points(self) -> TrackedPoints:
        """The map points."""
        ...

    @property
    def scale_factor(self) -> float:
        """ORB pyramid scale step."""
        ...

    def keyframe_votes(self, ids: NDArray[np.int64]) -> Counter[int]:
        """``{keyframe: how many of the points ids it observes}``."""
        ...

    def covisible(self, kf_id: int, n: int | None = None) -> list[tuple[int, int]]:
        """The (at most ``n``) keyframes sharing most points with ``kf_id``: ``(keyframe,
        shared)``, most shared first."""
        ...

    def keyframe_point_ids(self, kf_id: int) -> NDArray[np.int64]:
        """The points keyframe ``kf_id`` observes (-1 entries allowed, bad ones included)."""
        ...


@dataclass(frozen=True)
class MapPoints:
    """A loaded map's points (:class:`TrackedPoints`; none is bad)."""

    xyz: NDArray[np.float64]
    desc: NDArray[np.uint8]
    normal: NDArray[np.float64]
    min_dist: NDArray[np.float64]
    max_dist: NDArray[np.float64]
    bad: NDArray[np.bool_]


class LoadedMapView:
    """:class:`TrackingMap` over a :class:`VisualMap` (see the module docstring).
    ``point_keyframes``: its (P, K) observation matrix (:func:`.place.point_keyframe_matrix`),
    ``neighbours[k]``: keyframe ``k``'s covisible keyframes, most shared points first, with
    ``shared[k]`` the counts."""

    def __init__(self, visual_map: VisualMap) -> None:
        m = visual_map
        self.scale_factor = m.scale_factor
        self.n_keyframes = m.n_keyframes
        self.points = MapPoints(
            xyz=m.pt_xyz,
            desc=m.pt_desc,
            normal=m.pt_normal.astype(np.float64),
            min_dist=m.pt_min_dist_m.astype(np.float64),
            max_dist=m.pt_max_dist_m.astype(np.float64),
            bad=np.zeros(m.n_points, dtype=bool),
        )
        self.point_keyframes = point_keyframe_matrix(m)
        csc = self.point_keyframes.tocsc()
        self._kf_points: list[NDArray[np.int64]] = [
            csc.indices[csc.indptr[k] : csc.indptr[k + 1]].astype(np.int64)
            for k in range(m.n_keyframes)
        ]
        self.neighbours: list[NDArray[np.intp]] = []
        self.shared: list[NDArray[np.int64]] = []
        cov = m.covisibility
        for k in range(m.n_keyframes):
            rows = cov[(cov[:, 0] == k) | (cov[:, 1] == k)]
            order = np.argsort(-rows[:, 2], kind="stable")
            other = np.where(rows[:, 0] == k, rows[:, 1], rows[:, 0])
            self.neighbours.append(other[order].astype(np.intp))
            self.shared.append(rows[order, 2].astype(np.int64))

    def keyframe_votes(self, ids: NDArray[np.int64]) -> Counter[int]:
        """``{keyframe: how many of the points ids it observes}``, keyframes in id order."""
        if len(ids) == 0:
            return Counter()
        csr = self.point_keyframes
        start = csr.indptr[ids]
        run, position = expand_runs(csr.indptr[ids + 1] - start)
        counts = np.bincount(csr.indices[start[run] + position], minlength=self.n_keyframes)
        seen = np.flatnonzero(counts)
        return Counter(dict(zip(seen.tolist(), counts[seen].tolist(), strict=True)))

    def covisible(self, kf_id: int, n: int | None = None) -> list[tuple[int, int]]:
        """The (at most ``n``) keyframes sharing most points with ``kf_id``: ``(keyframe,
        shared)``, most shared first (ties: in the map's covisibility order)."""
        return list(
            zip(self.neighbours[kf_id][:n].tolist(), self.shared[kf_id][:n].tolist(), strict=True)
        )

    def keyframe_point_ids(self, kf_id: int) -> NDArray[np.int64]:
        """The points keyframe ``kf_id`` observes."""
        return self._kf_points[kf_id]

    def typical_keyframe_points(self) -> float:
        """Median number of points a keyframe observes (0 for an empty map)."""
        counts = [len(p) for p in self._kf_points]
        return float(np.median(counts)) if counts else 0.0
