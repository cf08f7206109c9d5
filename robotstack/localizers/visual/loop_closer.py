"""The mapper's loop closer (ORB-SLAM2's ``LoopClosing``), run once the map is finished.

1. Candidates: the keyframes in driving order through :class:`.loop_detection.LoopDetector`
   (place scores from a :class:`.place.PlaceIndex` over the map's points, covisibility
   consistency), among those at least ``loop.min_rank_gap`` keyframes older.
2. Geometric verification, best candidate first until one passes: the keyframe is placed
   against the points of the candidate and its covisible keyframes among the old ones
   (descriptor matching, PnP, refinement with a projection search, :class:`.tracking.Tracker`);
   with ``loop.min_inliers`` inliers, and within ``loop.max_distance_m`` and
   ``loop.max_angle_rad`` of its present pose, that pose relative to the candidate is a loop
   edge.
3. Correction: the planar pose graph over the essential graph (spanning tree and strong
   covisibility edges, :meth:`.map_store.MapStore.essential_edges`; :mod:`.loop_closing`)
   spreads the drift the loop edges show; every point moves with the oldest keyframe observing
   it.
4. The two sides of each loop are fused (:meth:`.local_mapping.LocalMapper.fuse`), then a
   full bundle adjustment refines every keyframe and point.

Frames: ``T_map_cam`` maps the camera optical frame into the map; planar poses are
``(x, y, yaw)`` of base_link in the map (the map is on one floor, at ``floor_z_m``). Units:
metres, radians.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from robotstack.localizers.visual.geometry3d import Matrix4, invert_pose, yaw_pose
from robotstack.localizers.visual.local_mapping import LocalMapper
from robotstack.localizers.visual.loop_closing import LoopEdge, optimize_pose_graph, relative
from robotstack.localizers.visual.loop_detection import LoopDetector
from robotstack.localizers.visual.map_store import MapStore
from robotstack.localizers.visual.matching import HAMMING_LOW, match_descriptors
from robotstack.localizers.visual.place import PlaceIndex
from robotstack.localizers.visual.tracking import Tracker

if TYPE_CHECKING:  # the settings' type only: mapping imports this module
    from robotstack.localizers.visual.mapping import MapperConfig


class LoopCloser:
    """Closes the loops of ``store`` (see the module docstring) with the ``tracker``'s pose
    solving and the ``local_mapper``'s fusion and global bundle adjustment. ``T_base_cam``:
    camera mount; ``floor_z_m``: base_link height of the floor plane. ``n_loops``: loop edges
    found."""

    def __init__(
        self,
        store: MapStore,
        config: MapperConfig,
        *,
        tracker: Tracker,
        local_mapper: LocalMapper,
        T_base_cam: Matrix4,
        floor_z_m: float,
    ) -> None:
        self._store = store
        self.config = config
        self._tracker = tracker
        self._local_mapper = local_mapper
        self.T_base_cam = T_base_cam
        self.T_cam_base = invert_pose(T_base_cam)
        self._floor_z_m = floor_z_m
        self.n_loops = 0

    def _planar_pose(self, T_map_cam: Matrix4) -> tuple[float, float, float]:
        """(x, y, yaw) of the base_link of a camera pose."""
        T = T_map_cam @ self.T_cam_base
        return float(T[0, 3]), float(T[1, 3]), float(np.arctan2(T[1, 0], T[0, 0]))

    def close_loops(self) -> None:
        """Detect loops, correct the keyframes and the points (see the module docstring)."""
        lc = self.config.loop
        kfs = self._store.live_keyframe_ids()
        node = {k: i for i, k in enumerate(kfs)}
        planar = np.array([self._planar_pose(self._store.keyframes[k].T_map_cam) for k in kfs])
        good = np.flatnonzero(~self._store.points.bad)
        index = PlaceIndex.of_points(
            self._store.points.desc[good], self._store.observation_matrix(good)
        )
        detector = LoopDetector(self._store, index, lc)
        one, two = np.array([0]), np.array([1])
        loops: list[LoopEdge] = []
        for i, k in enumerate(kfs):
            if i < lc.min_rank_gap:
                continue
            old = kfs[: i - lc.min_rank_gap + 1]
            for candidate in detector.detect(k, old):
                T_loop = self._place_against(k, old, candidate)
                if T_loop is None:
                    continue
                j = node[candidate]
                loop_pose = np.array([self._planar_pose(T_loop)])
                drift = relative(np.vstack([planar[i], loop_pose]), one, two)
                if (
                    np.hypot(*drift[0, :2]) > lc.max_distance_m
                    or abs(drift[0, 2]) > lc.max_angle_rad
                ):
                    continue
                dx, dy, dyaw = relative(np.vstack([planar[j], loop_pose]), one, two)[0].tolist()
                loops.append(LoopEdge(j, i, (dx, dy, dyaw)))
                break
        self.n_loops = len(loops)
        if not loops:
            return
        essential = [
            (node[a], node[b]) for a, b in self._store.essential_edges(lc.essential_min_shared)
        ]
        corrected = optimize_pose_graph(planar, np.array(essential, np.intp), loops, lc)
        delta: dict[int, Matrix4] = {}
        for (x, y, yaw), k in zip(corrected.tolist(), kfs, strict=True):
            kf = self._store.keyframes[k]
            new = yaw_pose(x, y, yaw, self._floor_z_m) @ self.T_base_cam
            delta[k] = new @ invert_pose(kf.T_map_cam)
            kf.T_map_cam = new
        pts = self._store.points
        good = np.flatnonzero(~pts.bad)
        for pid in good.tolist():
            observers = [k for k in pts.obs[pid] if k in delta]
            if observers:
                D = delta[min(observers)]
                pts.xyz[pid] = D[:3, :3] @ pts.xyz[pid] + D[:3, 3]
        self._store.update_points(good)
        for edge in loops:
            before = kfs[edge.first]
            side = [k for k, _ in self._store.covisible(before, self.config.fuse_keyframes)]
            self._local_mapper.fuse(kfs[edge.second], [before, *side])
        self._local_mapper.global_bundle_adjustment()

    def _place_against(self, k: int, old: list[int], candidate: int) -> Matrix4 | None:
        """``T_map_cam`` of keyframe ``k`` solved against the points of ``candidate`` and its
        covisible keyframes among ``old`` (descriptor matching, PnP, refinement with a
        projection search), or ``None`` with fewer than ``loop.min_inliers`` inliers."""
        allowed = set(old)
        neighbours = [candidate] + [
            n
            for n, _ in self._store.covisible(candidate, self.config.local_map_keyframes)
            if n in allowed
        ]
        ids = np.concatenate([self._store.keyframes[n].point_ids for n in neighbours])
        ids = np.unique(ids[ids >= 0])
        ids = ids[~self._store.points.bad[ids]]
        features = self._store.keyframes[k].features
        if len(ids) < self.config.min_matches:
            return None
        m = match_descriptors(
            features.descriptors, self._store.points.desc[ids], max_hamming=HAMMING_LOW, ratio=0.7
        )
        if len(m) < self.config.min_matches:
            return None
        kp = m.rows.astype(np.int64)
        pt = ids[m.keypoints]
        pose = self._tracker.solve_pnp(features, kp, pt, self._store.keyframes[k].T_map_cam)
        if pose is None:
            return None
        refined = self._tracker.refine_with_local_map(features, ids, pose)
        if refined is None or len(refined.points) < self.config.loop.min_inliers:
            return None
        return refined.T_map_cam
