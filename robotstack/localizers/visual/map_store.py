"""The mapper's map: keyframes, map points and their observations (ORB-SLAM2's ``Map``,
``KeyFrame`` and ``MapPoint``), and its export to a :class:`VisualMap`.

:class:`MapStore` is the only writer of observations: adding, erasing and moving one (point
fusion, :meth:`MapStore.replace_point`) also updates the covisibility graph, so a query
(:meth:`MapStore.covisible`) reads the shared-point counts instead of scanning observations.
It also keeps the keyframes' spanning tree (:mod:`.spanning_tree`): a keyframe's parent is the
older keyframe sharing most points with it (ties: the oldest; none sharing any: the keyframe
before it in driving order), set once its local mapping is over (when the next keyframe is
added, or when the tree is first read); erasing a keyframe re-attaches its children. The
essential graph (:meth:`MapStore.essential_edges`) is that tree plus the strong covisibility
edges.
A point's normal (mean viewing direction), distance range and representative descriptor are
recomputed on request (:meth:`MapStore.update_points`) after its observations or position
changed. Culled keyframes and bad points stay in the lists (their ids are stable) with
``bad`` set and no observations.

Frames: ``Keyframe.T_map_cam`` maps the camera optical frame into the map; point positions are
in the map frame. Units: metres, pixels.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse
from numpy.typing import NDArray

from robotstack.errors import InputError
from robotstack.localizers.visual.frontend import hamming_rows
from robotstack.localizers.visual.geometry3d import Matrix4, invert_pose
from robotstack.localizers.visual.model import StereoFeatures, VisualMap
from robotstack.localizers.visual.posed_map import covisibility_edges
from robotstack.localizers.visual.runs import expand_runs
from robotstack.localizers.visual.spanning_tree import SpanningTree
from robotstack.stereo import StereoCalibration


@dataclass
class Keyframe:
    """A keyframe: its features, pose, ``point_ids[i]`` the map point of keypoint ``i`` (-1:
    none), ``rank`` (its id: insertion order), the odometry pose at its stamp (4x4
    ``T_odom_base``, when odometry was given) and whether it was culled (``bad``)."""

    features: StereoFeatures
    T_map_cam: Matrix4
    point_ids: NDArray[np.int64]
    rank: int
    T_odom_base: Matrix4 | None = None
    bad: bool = False


@dataclass
class PointStore:
    """Growable map point arrays, row = point id: map-frame position (m), representative
    descriptor, mean viewing direction (unit), scale-invariance distance range (m), frames in
    which it was found as an inlier / predicted visible, the rank of the keyframe that created
    it, ``bad`` (erased or merged); ``obs[p]`` is ``{keyframe id: keypoint index}`` in the
    order the observations were added (written through :class:`MapStore` only)."""

    xyz: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    desc: NDArray[np.uint8] = field(default_factory=lambda: np.zeros((0, 32), np.uint8))
    normal: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    min_dist: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    max_dist: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    found: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    visible: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    created_rank: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    bad: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, bool))
    obs: list[dict[int, int]] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.obs)

    def add(
        self, xyz: NDArray[np.float64], desc: NDArray[np.uint8], rank: int
    ) -> NDArray[np.int64]:
        """Append points (no observations yet); their ids."""
        n, start = len(xyz), len(self.obs)
        self.xyz = np.vstack([self.xyz, xyz])
        self.desc = np.vstack([self.desc, desc])
        self.normal = np.vstack([self.normal, np.zeros((n, 3))])
        self.min_dist = np.concatenate([self.min_dist, np.zeros(n)])
        self.max_dist = np.concatenate([self.max_dist, np.zeros(n)])
        self.found = np.concatenate([self.found, np.ones(n, np.int64)])
        self.visible = np.concatenate([self.visible, np.ones(n, np.int64)])
        self.created_rank = np.concatenate([self.created_rank, np.full(n, rank, np.int64)])
        self.bad = np.concatenate([self.bad, np.zeros(n, bool)])
        self.obs.extend({} for _ in range(n))
        return np.arange(start, start + n, dtype=np.int64)


class MapStore:
    """Keyframes (``keyframes[id]``), map points (:class:`PointStore`), their observations and
    the covisibility graph and spanning tree. ``n_levels``: ORB pyramid levels;
    ``scale_factor``: the pyramid's scale step (set from the frames), both for the points'
    distance ranges."""

    def __init__(self, *, n_levels: int) -> None:
        self.keyframes: list[Keyframe] = []
        self.points = PointStore()
        self.n_levels = n_levels
        self.scale_factor = 1.2
        # _shared[a][b]: keypoint indices of keyframe a whose points keyframe b observes too
        self._shared: list[dict[int, set[int]]] = []
        self._tree = SpanningTree()
        self._unparented: list[int] = []  # keyframes whose parent is not chosen yet

    @property
    def n_keyframes(self) -> int:
        """Keyframes currently in the map (culled ones excluded)."""
        return sum(not kf.bad for kf in self.keyframes)

    @property
    def n_points(self) -> int:
        """Map points currently in the map (bad ones excluded)."""
        return int(np.count_nonzero(~self.points.bad))

    def add_keyframe(
        self, features: StereoFeatures, T_map_cam: Matrix4, T_odom_base: Matrix4 | None
    ) -> Keyframe:
        """A new keyframe at ``T_map_cam``, without observations yet (the keyframes before it
        get their parents now)."""
        self._settle_parents()
        kf = Keyframe(
            features=features,
            T_map_cam=T_map_cam.copy(),
            point_ids=np.full(len(features), -1, dtype=np.int64),
            rank=len(self.keyframes),
            T_odom_base=T_odom_base,
        )
        self.keyframes.append(kf)
        self._shared.append({})
        self._tree.add(kf.rank)
        if kf.rank > 0:
            self._unparented.append(kf.rank)
        return kf

    def last_keyframe_id(self) -> int:
        """The newest keyframe not culled."""
        return max(i for i, kf in enumerate(self.keyframes) if not kf.bad)

    def previous_keyframe_id(self, kf_id: int) -> int | None:
        """The keyframe before ``kf_id`` in driving order (culled ones skipped)."""
        earlier = [k for k in range(kf_id) if not self.keyframes[k].bad]
        return earlier[-1] if earlier else None

    def live_keyframe_ids(self) -> list[int]:
        """Ids of the keyframes not culled, in driving order."""
        return [k for k, kf in enumerate(self.keyframes) if not kf.bad]

    def observation_matrix(self, ids: NDArray[np.int64]) -> scipy.sparse.csr_matrix:
        """Sparse (len(ids), keyframes) 0/1 matrix: which keyframes observe the points ``ids``
        (columns: keyframe ids, culled ones included and empty)."""
        rows = [r for r, pid in enumerate(ids.tolist()) for _ in self.points.obs[pid]]
        cols = [k for pid in ids.tolist() for k in self.points.obs[pid]]
        return scipy.sparse.csr_matrix(
            (np.ones(len(rows), np.float32), (rows, cols)), shape=(len(ids), len(self.keyframes))
        )

    def keyframe_votes(self, ids: NDArray[np.int64]) -> Counter[int]:
        """``{keyframe: how many of the points ids it observes}``, in the order the points'
        observations meet the keyframes."""
        votes: Counter[int] = Counter()
        for pid in ids.tolist():
            votes.update(self.points.obs[pid].keys())
        return votes

    def keyframe_point_ids(self, kf_id: int) -> NDArray[np.int64]:
        """Keyframe ``kf_id``'s point of each keypoint (-1: none)."""
        return self.keyframes[kf_id].point_ids

    def n_observations(self, ids: NDArray[np.int64]) -> NDArray[np.int64]:
        """Keyframes observing each point of ``ids``."""
        return np.array([len(self.points.obs[int(p)]) for p in ids], dtype=np.int64)

    # ------------------------------------------------------------------ observations

    def add_points(
        self, kf: Keyframe, keypoints: NDArray[np.int64], xyz_map: NDArray[np.float64]
    ) -> NDArray[np.int64]:
        """New points at ``xyz_map`` (N, 3) observed by ``kf``'s ``keypoints`` (their
        descriptors); their ids. Their normals etc. are not set: see :meth:`update_points`."""
        ids = self.points.add(xyz_map, kf.features.descriptors[keypoints], kf.rank)
        for kp, pid in zip(keypoints.tolist(), ids.tolist(), strict=True):
            self.add_observation(pid, kf.rank, kp)
        return ids

    def add_observation(self, pid: int, kf_id: int, kp: int) -> None:
        """Keypoint ``kp`` of keyframe ``kf_id`` observes point ``pid``."""
        obs = self.points.obs[pid]
        mine = self._shared[kf_id]
        for other, other_kp in obs.items():
            mine.setdefault(other, set()).add(kp)
            self._shared[other].setdefault(kf_id, set()).add(other_kp)
        obs[kf_id] = kp
        self.keyframes[kf_id].point_ids[kp] = pid

    def erase_observation(self, pid: int, kf_id: int) -> None:
        """Keyframe ``kf_id`` no longer observes ``pid`` (nothing when it did not)."""
        obs = self.points.obs[pid]
        kp = obs.pop(kf_id, None)
        if kp is None:
            return
        self.keyframes[kf_id].point_ids[kp] = -1
        mine = self._shared[kf_id]
        for other, other_kp in obs.items():
            _discard(mine, other, kp)
            _discard(self._shared[other], kf_id, other_kp)

    def erase_point(self, pid: int) -> None:
        """Erase every observation of ``pid`` and mark it bad."""
        for kf_id in list(self.points.obs[pid]):
            self.erase_observation(pid, kf_id)
        self.points.bad[pid] = True

    def mark_unobserved_bad(self, ids: NDArray[np.int64]) -> None:
        """Mark the points of ``ids`` left without observations bad."""
        for pid in ids.tolist():
            if not self.points.obs[pid]:
                self.points.bad[pid] = True

    def replace_point(self, drop: int, keep: int) -> None:
        """Move ``drop``'s observations to ``keep`` (ORB-SLAM2's MapPoint::Replace): a keyframe
        observing both keeps ``keep``'s keypoint; ``drop`` becomes bad."""
        pts = self.points
        for k, kp in list(pts.obs[drop].items()):
            self.erase_observation(drop, k)
            if k not in pts.obs[keep]:
                self.add_observation(keep, k, kp)
        pts.found[keep] += pts.found[drop]
        pts.visible[keep] += pts.visible[drop]
        pts.bad[drop] = True

    def erase_keyframe(self, kf_id: int) -> None:
        """Cull keyframe ``kf_id``: its observations are erased, points left without any are
        marked bad, its children in the spanning tree get new parents
        (:meth:`.spanning_tree.SpanningTree.remove`). The first keyframe (it carries the map
        frame) is refused."""
        if kf_id == 0:
            raise InputError("the first keyframe carries the map frame", field="kf_id")
        self._settle_parents()
        kf = self.keyframes[kf_id]
        for pid in kf.point_ids[kf.point_ids >= 0].tolist():
            self.erase_observation(pid, kf_id)
            if not self.points.obs[pid]:
                self.points.bad[pid] = True
        kf.bad = True
        self._tree.remove(kf_id, self.shared_counts)

    # ------------------------------------------------------------------ covisibility

    def shared_counts(self, kf_id: int) -> dict[int, int]:
        """``{keyframe: points it shares with kf_id}`` (the covisibility graph's edges of
        ``kf_id``), kept up to date by the observation updates."""
        return {k: len(kps) for k, kps in self._shared[kf_id].items()}

    def covisible(self, kf_id: int, n: int | None = None) -> list[tuple[int, int]]:
        """The (at most ``n``) keyframes sharing most points with ``kf_id``: ``(keyframe,
        shared)``, most shared first; among equal counts, in the order a scan of ``kf_id``'s
        keypoints (by index, each point's observers in the order they were added) meets them."""
        obs = self.points.obs
        point_ids = self.keyframes[kf_id].point_ids

        def order(item: tuple[int, set[int]]) -> tuple[int, int, int]:
            other, kps = item
            first = min(kps)
            return (-len(kps), first, list(obs[int(point_ids[first])]).index(other))

        ranked = sorted(self._shared[kf_id].items(), key=order)
        return [(k, len(kps)) for k, kps in ranked[:n]]

    # ------------------------------------------------------------------ spanning tree

    def parent(self, kf_id: int) -> int:
        """The parent of keyframe ``kf_id`` in the spanning tree (-1: the first keyframe)."""
        self._settle_parents()
        return self._tree.parent(kf_id)

    def children(self, kf_id: int) -> frozenset[int]:
        """The keyframes whose parent is ``kf_id``."""
        self._settle_parents()
        return self._tree.children(kf_id)

    def essential_edges(self, min_shared: int) -> list[tuple[int, int]]:
        """ORB-SLAM2's essential graph without the loop edges: ``(a, b)`` with ``a < b`` for
        every spanning-tree edge and every pair of keyframes sharing at least ``min_shared``
        points, sorted."""
        self._settle_parents()
        edges = {(min(a, b), max(a, b)) for a, b in self._tree.edges()}
        for a in self.live_keyframe_ids():
            edges.update(
                (a, b) for b, kps in self._shared[a].items() if a < b and len(kps) >= min_shared
            )
        return sorted(edges)

    def _settle_parents(self) -> None:
        """Choose the parent of every keyframe that has none yet (see the module docstring)."""
        for k in self._unparented:
            if self.keyframes[k].bad:
                continue
            older = [(n, o) for o, n in self.shared_counts(k).items() if o < k]
            if older:
                parent = min(older, key=lambda item: (-item[0], item[1]))[1]
            else:
                previous = self.previous_keyframe_id(k)
                assert previous is not None  # keyframe 0 is never erased
                parent = previous
            self._tree.set_parent(k, parent)
        self._unparented.clear()

    # ------------------------------------------------------------------ points

    def update_points(self, ids: NDArray[np.int64]) -> None:
        """Mean viewing direction, distance range (from the first observing keyframe) and
        representative descriptor (least median Hamming distance to the other observations)
        of the given points, vectorised over all their observations."""
        pts = self.points
        obs_pt, obs_kf, obs_kp = [], [], []
        for pid in ids.tolist():
            for k, kp in pts.obs[pid].items():
                obs_pt.append(pid)
                obs_kf.append(k)
                obs_kp.append(kp)
        if not obs_pt:
            return
        o_pt = np.asarray(obs_pt, np.int64)
        o_kf = np.asarray(obs_kf, np.int64)
        o_kp = np.asarray(obs_kp, np.int64)
        octave = np.empty(len(o_pt), np.int64)
        desc = np.empty((len(o_pt), 32), np.uint8)
        centre = np.empty((len(o_pt), 3))
        for k in np.unique(o_kf).tolist():
            sel = o_kf == k
            kf = self.keyframes[k]
            octave[sel] = kf.features.octaves[o_kp[sel]]
            desc[sel] = kf.features.descriptors[o_kp[sel]]
            centre[sel] = kf.T_map_cam[:3, 3]
        order = np.lexsort((o_kf, o_pt))
        o_pt, o_kf, octave, desc, centre = (
            o_pt[order],
            o_kf[order],
            octave[order],
            desc[order],
            centre[order],
        )
        group_start = np.flatnonzero(np.r_[True, o_pt[1:] != o_pt[:-1]])
        group_size = np.diff(np.r_[group_start, len(o_pt)])
        uniq = o_pt[group_start]
        rays = pts.xyz[o_pt] - centre
        dist = np.linalg.norm(rays, axis=1)
        unit = rays / np.maximum(dist, 1e-9)[:, None]
        normal = np.add.reduceat(unit, group_start, axis=0)
        pts.normal[uniq] = normal / np.maximum(np.linalg.norm(normal, axis=1), 1e-9)[:, None]
        scale = self.scale_factor
        pts.max_dist[uniq] = dist[group_start] * scale ** octave[group_start]
        pts.min_dist[uniq] = pts.max_dist[uniq] / scale ** (self.n_levels - 1)
        # Representative descriptor: all ordered pairs (i, j) within each point's observations.
        size_of = np.repeat(group_size, group_size)
        start_of = np.repeat(group_start, group_size)
        member, offset = expand_runs(size_of)
        partner = np.repeat(start_of, size_of) + offset
        d = hamming_rows(desc[member], desc[partner])
        pair_order = np.lexsort((d, member))
        d_sorted = d[pair_order]
        first_pair = np.cumsum(size_of) - size_of
        median = d_sorted[first_pair + (size_of - 1) // 2]
        best = np.full(len(uniq), -1, np.int64)
        owner = np.repeat(np.arange(len(uniq)), group_size)
        by_median = np.lexsort((median, owner))
        first = np.r_[True, owner[by_median][1:] != owner[by_median][:-1]]
        best[owner[by_median][first]] = by_median[first]
        pts.desc[uniq] = desc[best]

    # ------------------------------------------------------------------ export

    def export(
        self, *, calibration: StereoCalibration, T_base_cam: Matrix4, condition: str
    ) -> VisualMap:
        """The map as a :class:`VisualMap`: the keyframes not culled in driving order with all
        their keypoints, the points they observe renumbered (``calibration``, ``T_base_cam``
        (camera optical to base_link) and ``condition`` are stored with it)."""
        T_cam_base = invert_pose(T_base_cam)
        pts = self.points
        kfs = [kf for kf in self.keyframes if not kf.bad]
        used = np.zeros(len(pts), dtype=bool)
        for kf in kfs:
            ids = kf.point_ids[kf.point_ids >= 0]
            used[ids[~pts.bad[ids]]] = True
        new_id = np.full(len(pts), -1, dtype=np.int64)
        new_id[used] = np.arange(np.count_nonzero(used))
        # Every keypoint is kept; mapfile.save_map drops those without a point (compact).
        rows = [np.arange(len(kf.features)) for kf in kfs]
        offsets = np.concatenate([[0], np.cumsum([len(r) for r in rows])]).astype(np.int64)

        def gather(getter: Callable[[Keyframe], NDArray[np.generic]]) -> list[NDArray[np.generic]]:
            return [getter(kf)[r] for kf, r in zip(kfs, rows, strict=True)]

        kp_point = np.concatenate(
            [
                np.where(kf.point_ids[r] >= 0, new_id[np.maximum(kf.point_ids[r], 0)], -1)
                for kf, r in zip(kfs, rows, strict=True)
            ]
        ).astype(np.int32)
        kf_T = np.array([kf.T_map_cam for kf in kfs])
        old_ids = np.flatnonzero(used)
        n_obs = np.bincount(kp_point[kp_point >= 0], minlength=len(old_ids)).astype(np.int32)
        return VisualMap(
            kf_stamps_ns=np.array([kf.features.stamp_ns for kf in kfs], dtype=np.int64),
            kf_T_map_cam=kf_T,
            kf_offsets=offsets,
            kp_px=np.concatenate(gather(lambda kf: kf.features.keypoints_px)).astype(np.float32),
            kp_octave=np.concatenate(gather(lambda kf: kf.features.octaves)).astype(np.int8),
            kp_depth_m=np.concatenate(gather(lambda kf: kf.features.depth_m)).astype(np.float32),
            kp_desc=np.concatenate(gather(lambda kf: kf.features.descriptors)).astype(np.uint8),
            kp_point=kp_point,
            pt_xyz=pts.xyz[old_ids].copy(),
            pt_desc=pts.desc[old_ids].copy(),
            pt_normal=pts.normal[old_ids].astype(np.float32),
            pt_min_dist_m=pts.min_dist[old_ids].astype(np.float32),
            pt_max_dist_m=pts.max_dist[old_ids].astype(np.float32),
            pt_n_obs=n_obs,
            covisibility=covisibility_edges(offsets, kp_point, len(old_ids)),
            reference_line=np.array([(T @ T_cam_base)[:3, 3] for T in kf_T]).reshape(-1, 3),
            calibration=calibration,
            T_base_cam=T_base_cam.copy(),
            scale_factor=self.scale_factor,
            condition=condition,
            T_align=np.eye(4),
        )


def _discard(shared: dict[int, set[int]], other: int, kp: int) -> None:
    kps = shared[other]
    kps.discard(kp)
    if not kps:
        del shared[other]
