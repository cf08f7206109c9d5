"""The mapper's local mapping (ORB-SLAM2's ``LocalMapping``): what happens to the map when the
tracker (:mod:`.tracking`) hands it a new keyframe, and the global bundle adjustment.

1. The keyframe's inlier keypoints observe the points they matched; new map points come from
   its unmatched stereo keypoints (:meth:`LocalMapper.create_points`; viewing direction and
   scale-invariance distances ``dmax = dist * scale ** octave``,
   ``dmin = dmax / scale ** (n_levels - 1)``, :meth:`.map_store.MapStore.update_points`).
2. Recently created points found in too few of the frames that should see them, or observed by
   too few keyframes, are culled (:mod:`.culling`).
3. New map points from matches between the keyframe and its best covisible keyframes
   (:meth:`LocalMapper.triangulate`; ORB-SLAM2's CreateNewMapPoints: :mod:`.epipolar_matching`,
   :mod:`.triangulation`), when ``config.triangulation_keyframes`` is not 0.
4. Fusion (:meth:`LocalMapper.fuse`): points projected between the keyframe and its best
   covisible keyframes gain observations or are merged with a duplicate.
5. Local bundle adjustment (:mod:`.bundle`) over the keyframe and its best covisible
   keyframes, with the keyframes outside the window that see the same points held fixed (and
   the first keyframe always fixed: it carries the map frame), plus the floor prior and the
   odometry factors between consecutive keyframes (:meth:`LocalMapper._pose_factors`).
6. Redundant covisible keyframes are culled (:mod:`.culling`).

Frames: ``T_map_cam`` maps the camera optical frame into the map; ``T_base_cam`` is the camera
mount (camera optical to base_link). Units: metres, radians, pixels.
"""

from __future__ import annotations

import itertools
from collections import Counter
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from robotstack.localizers.visual.bundle import (
    BundleResult,
    Observations,
    PoseFactors,
    bundle_adjust,
    inlier_mask,
    planar_motion,
)
from robotstack.localizers.visual.culling import recent_points_to_cull, redundant_keyframes
from robotstack.localizers.visual.epipolar_matching import search_for_triangulation
from robotstack.localizers.visual.full_bundle import full_bundle_adjust
from robotstack.localizers.visual.geometry3d import Matrix4, invert_pose, transform_points
from robotstack.localizers.visual.map_store import Keyframe, MapStore
from robotstack.localizers.visual.matching import HAMMING_LOW, search_by_projection
from robotstack.localizers.visual.model import (
    StereoFeatures,
    camera_points,
    close_right_x,
    disparity_depth_m,
)
from robotstack.localizers.visual.triangulation import (
    TriangulationChecks,
    View,
    median_depth_m,
    stereo_cos_parallax,
    triangulate_pairs,
    wide_enough,
)
from robotstack.stereo import StereoCalibration

if TYPE_CHECKING:  # the settings' type only: mapping imports this module
    from robotstack.localizers.visual.mapping import MapperConfig


class LocalMapper:
    """Local mapping on ``store`` (see the module docstring). ``calibration``: rectified
    intrinsics; ``T_base_cam``: camera mount; ``floor_z_m``: base_link height of the floor
    plane in the map (the floor prior, with ``config.floor``). Counts what it did:
    ``n_local_ba``, ``n_culled_points``, ``n_culled_keyframes``, ``n_fused`` (points that
    gained observations by fusion), ``n_global_ba``, ``n_triangulated`` (points created from
    two keyframes' matches, :meth:`triangulate`)."""

    def __init__(
        self,
        store: MapStore,
        config: MapperConfig,
        *,
        calibration: StereoCalibration,
        T_base_cam: Matrix4,
        floor_z_m: float,
    ) -> None:
        self._store = store
        self.config = config
        self.calibration = calibration
        self.T_base_cam = T_base_cam
        self._floor_z_m = floor_z_m
        self.n_local_ba = 0
        self.n_culled_points = 0
        self.n_culled_keyframes = 0
        self.n_fused = 0
        self.n_global_ba = 0
        self.n_triangulated = 0
        # Point ids created by :meth:`triangulate` (True), grown as the store grows.
        self._triangulated = np.zeros(0, dtype=bool)

    def insert_keyframe(
        self,
        features: StereoFeatures,
        T_map_cam: Matrix4,
        matched_kp: NDArray[np.int64],
        matched_pt: NDArray[np.int64],
        T_odom_base: Matrix4 | None,
    ) -> tuple[Keyframe, list[int]]:
        """Insert a tracked frame as a keyframe (its inlier keypoints ``matched_kp`` observe
        ``matched_pt``) and run local mapping on it: new points, recent-point culling, fusion,
        local BA, keyframe culling. The keyframe and the ids of the keyframes culled."""
        kf = self._store.add_keyframe(features, T_map_cam, T_odom_base)
        kf_id = kf.rank
        for kp, pid in zip(matched_kp.tolist(), matched_pt.tolist(), strict=True):
            self._store.add_observation(pid, kf_id, kp)
        self.create_points(kf)
        self._store.update_points(np.unique(matched_pt))
        self._cull_points()
        self.triangulate(kf_id)
        self.fuse(kf_id)
        self._local_bundle_adjustment(kf_id)
        return kf, self._cull_keyframes(kf_id)

    def create_points(self, kf: Keyframe, *, every_stereo_match: bool = False) -> None:
        """New map points from the keyframe's stereo keypoints that have no point yet: all
        those with front-end depth, and the far stereo matches (no front-end depth; depth from
        their disparity, up to ``max_point_depth_baselines``) until there are
        ``min_new_points`` (ORB-SLAM2 adds far points until it has 100; outdoors, with few
        close points, far ones are what keeps rotation observable). The first keyframe takes
        every stereo match (``every_stereo_match``), as ORB-SLAM2's stereo initialisation."""
        f = kf.features
        calib = self.calibration
        free = kf.point_ids < 0
        close = np.flatnonzero(free & np.isfinite(f.depth_m))
        far_depth = disparity_depth_m(f)
        far_ok = (
            free
            & ~np.isfinite(f.depth_m)
            & (far_depth <= self.config.max_point_depth_baselines * calib.baseline_m)
        )
        far = np.flatnonzero(far_ok)
        if not every_stereo_match:
            budget = self._budget_scale(kf)
            min_new = round(budget * self.config.min_new_points)
            far = far[np.argsort(far_depth[far])][: max(min_new - len(close), 0)]
        cand = np.concatenate([close, far])
        if not every_stereo_match:
            depth_order = np.argsort(
                np.where(np.isfinite(f.depth_m[cand]), f.depth_m[cand], far_depth[cand])
            )
            cand = cand[depth_order[: round(budget * self.config.max_new_points)]]
        if len(cand) == 0:
            return
        z = np.where(np.isfinite(f.depth_m[cand]), f.depth_m[cand], far_depth[cand])
        xyz_cam = camera_points(f, cand, z)
        ids = self._store.add_points(kf, cand, transform_points(kf.T_map_cam, xyz_cam))
        self._store.update_points(ids)

    def triangulate(self, kf_id: int) -> None:
        """ORB-SLAM2's CreateNewMapPoints: with each of its ``triangulation_keyframes`` best
        covisible keyframes whose baseline is wide enough for the scene
        (:func:`.triangulation.wide_enough`), the keypoints of both without a map point are
        matched under the epipolar constraint (:mod:`.epipolar_matching`) and triangulated
        (:func:`.triangulation.triangulate_pairs`: parallax, depth, reprojection, scale
        checks); each point kept is observed by both keyframes and is a recent point for
        culling like the stereo ones. Two monocular rays need the parallax of a stereo match
        at ``close_depth_baselines`` (1.6° at 35 baselines; ORB-SLAM2 takes 1.15°, cosine
        0.9998): a triangulated point is then as well determined as the farthest stereo point
        the tracker trusts as close (on KITTI every 3rd frame keyframe ATE after Sim(3) 0.090
        → 0.069 m with 5 keyframes)."""
        c = self.config
        if c.triangulation_keyframes == 0:
            return
        store = self._store
        kf = store.keyframes[kf_id]
        checks = TriangulationChecks(max_cos_parallax=stereo_cos_parallax(c.close_depth_baselines))
        created: list[NDArray[np.int64]] = []
        for k, _ in store.covisible(kf_id, c.triangulation_keyframes):
            other = store.keyframes[k]
            seen = other.point_ids[other.point_ids >= 0]
            if not wide_enough(
                kf.T_map_cam,
                other.T_map_cam,
                stereo_baseline_m=self.calibration.baseline_m,
                median_depth2_m=median_depth_m(other.T_map_cam, store.points.xyz[seen]),
            ):
                continue
            view1 = View(kf.features, kf.T_map_cam)
            view2 = View(other.features, other.T_map_cam)
            rows1, rows2 = search_for_triangulation(
                view1, kf.point_ids < 0, view2, other.point_ids < 0, ratio=c.triangulation_ratio
            )
            tri = triangulate_pairs(view1, rows1, view2, rows2, checks)
            keep = np.flatnonzero(tri.ok)
            if len(keep) == 0:
                continue
            ids = store.add_points(kf, rows1[keep], tri.xyz_map[keep])
            for pid, kp in zip(ids.tolist(), rows2[keep].tolist(), strict=True):
                store.add_observation(pid, k, kp)
            created.append(ids)
        if created:
            ids = np.concatenate(created)
            store.update_points(ids)
            self.n_triangulated += len(ids)
            self._triangulated_mask()[ids] = True

    def _triangulated_mask(self) -> NDArray[np.bool_]:
        """Whether each point id of the store came from :meth:`triangulate`."""
        grow = len(self._store.points) - len(self._triangulated)
        if grow > 0:
            self._triangulated = np.concatenate([self._triangulated, np.zeros(grow, bool)])
        return self._triangulated

    def bundle_points(self, ids: NDArray[np.int64]) -> NDArray[np.int64]:
        """The points of ``ids`` that local bundle adjustment optimises: those observed by two
        keyframes or more, a triangulated point (:meth:`triangulate`) only once a third
        keyframe observes it. A point seen by one keyframe is fixed by its stereo depth
        alone: leaving it out halves the problem and changes no pose. Two monocular
        observations of a triangulated point only repeat the epipolar constraint of its
        creation, and a wrong match along the epipolar line fits them exactly; in the window
        they pulled the poses: on KITTI every 3rd frame keyframe ATE after Sim(3) 0.138 m,
        0.091 m when they wait for a third view (0.093 m without triangulation)."""
        n_obs = self._store.n_observations(ids)
        two_view = self._triangulated_mask()[ids] & (n_obs < 3)
        return ids[(n_obs >= 2) & ~two_view]

    def _budget_scale(self, kf: Keyframe) -> float:
        """Factor on the new-point budgets (``min_new_points``, ``max_new_points``): the
        distance from the previous keyframe in units of ``min_keyframe_distance_m``, at least 1.
        The budgets are for a keyframe after the shortest keyframe step; a keyframe after a
        longer one sees more new ground (KITTI every 3rd frame: 3 m), so the map keeps its
        density per metre driven whatever the frame rate."""
        prev = self._store.previous_keyframe_id(kf.rank)
        if prev is None or self.config.min_keyframe_distance_m <= 0:
            return 1.0
        step = invert_pose(self._store.keyframes[prev].T_map_cam) @ kf.T_map_cam
        return max(1.0, float(np.linalg.norm(step[:3, 3])) / self.config.min_keyframe_distance_m)

    def fuse(self, kf_id: int, neighbours: list[int] | None = None) -> None:
        """ORB-SLAM2's SearchInNeighbors: the new keyframe's points are projected into its
        ``fuse_keyframes`` best covisible keyframes (or ``neighbours``: the other side of a
        loop) and theirs into it; a point that lands on a
        keypoint without a point gains that observation, one that lands on another point's
        keypoint is merged with it (the one with more observations stays). Tracking misses
        some points; without this their keypoints become duplicate points that split the
        observations bundle adjustment needs."""
        if neighbours is None:
            neighbours = [k for k, _ in self._store.covisible(kf_id, self.config.fuse_keyframes)]
        touched: set[int] = set()
        ids = self._store.keyframes[kf_id].point_ids
        own = ids[ids >= 0]
        for k in neighbours:
            touched |= self._fuse_into(k, own)
            theirs = self._store.keyframes[k].point_ids
            touched |= self._fuse_into(kf_id, theirs[theirs >= 0])
            own = ids[ids >= 0]
        alive = [p for p in touched if not self._store.points.bad[p]]
        if alive:
            self._store.update_points(np.asarray(sorted(alive), dtype=np.int64))
        self.n_fused += len(touched)

    def _fuse_into(self, kf_id: int, pids: NDArray[np.int64]) -> set[int]:
        """Project ``pids`` into keyframe ``kf_id`` and fuse (see :meth:`fuse`); the point
        ids that gained observations."""
        pts = self._store.points
        kf = self._store.keyframes[kf_id]
        pids = np.unique(pids[~pts.bad[pids]])
        pids = np.asarray([p for p in pids.tolist() if kf_id not in pts.obs[p]], dtype=np.int64)
        if len(pids) == 0:
            return set()
        vis, matches = search_by_projection(
            kf.features,
            invert_pose(kf.T_map_cam),
            xyz_map=pts.xyz[pids],
            normals_map=pts.normal[pids],
            min_distance_m=pts.min_dist[pids],
            max_distance_m=pts.max_dist[pids],
            descriptors=pts.desc[pids],
            scale_factor=self._store.scale_factor,
            n_levels=self.config.n_levels,
            radius_px=self.config.fuse_radius_px,
            max_hamming=HAMMING_LOW,
            ratio=self.config.fuse_ratio,
        )
        touched: set[int] = set()
        for row, kp in zip(matches.rows.tolist(), matches.keypoints.tolist(), strict=True):
            pid = int(pids[vis.index[row]])
            if pts.bad[pid] or kf_id in pts.obs[pid]:
                continue
            other = int(kf.point_ids[kp])
            if other < 0:
                self._store.add_observation(pid, kf_id, kp)
                touched.add(pid)
            elif other != pid and not pts.bad[other]:
                keep, drop = (
                    (pid, other) if len(pts.obs[pid]) >= len(pts.obs[other]) else (other, pid)
                )
                self._store.replace_point(drop, keep)
                touched.add(keep)
        return touched

    def _cull_points(self) -> None:
        """Erase the recent points (created up to 3 keyframes ago) that :mod:`.culling` finds
        bad."""
        pts = self._store.points
        current = len(self._store.keyframes) - 1
        since = current - pts.created_rank
        recent = np.flatnonzero(~pts.bad & (since <= 3))
        if len(recent) == 0:
            return
        n_kf = self._store.n_observations(recent)
        cull = recent_points_to_cull(
            found=pts.found[recent],
            visible=pts.visible[recent],
            n_keyframes=n_kf,
            keyframes_since_creation=since[recent],
            min_found_ratio=self.config.cull_found_ratio,
            min_keyframes=self.config.cull_min_keyframes,
        )
        for pid in recent[cull].tolist():
            self._store.erase_point(pid)
        self.n_culled_points += int(np.count_nonzero(cull))

    def _local_bundle_adjustment(self, kf_id: int) -> None:
        """Bundle adjustment of ``kf_id`` and its best covisible keyframes and the points they
        see twice or more; the keyframes outside that also see them (the most sharing), the
        previous keyframe and the first are held fixed."""
        c = self.config
        window = [kf_id] + [k for k, _ in self._store.covisible(kf_id, c.ba_window_keyframes - 1)]
        ids = np.concatenate([self._store.keyframes[k].point_ids for k in window])
        ids = np.unique(ids[ids >= 0])
        ids = self.bundle_points(ids[~self._store.points.bad[ids]])
        if len(ids) == 0:
            return
        outside: Counter[int] = Counter()
        for pid in ids.tolist():
            outside.update(k for k in self._store.points.obs[pid] if k not in window)
        fixed = [k for k, _ in outside.most_common(c.ba_fixed_keyframes)]
        previous = self._store.previous_keyframe_id(kf_id)
        if previous is not None and previous not in window and previous not in fixed:
            fixed.append(previous)  # ties the new keyframe to the odometry chain
        if 0 in window:
            window.remove(0)
            fixed.append(0)
        if not fixed:
            oldest = min(window)
            window.remove(oldest)
            fixed.append(oldest)
        cams = window + fixed
        fixed_mask = np.zeros(len(cams), dtype=bool)
        fixed_mask[len(window) :] = True
        obs, kf_arr = self._observations(cams, ids)
        result = bundle_adjust(
            self._cameras(cams),
            self._store.points.xyz[ids],
            obs,
            calibration=self.calibration,
            scale_factor=self._store.scale_factor,
            fixed_cameras=fixed_mask,
            max_evaluations=c.ba_max_evaluations,
            factors=self._pose_factors(cams),
        )
        self.n_local_ba += 1
        self._apply_bundle(result, window, ids, obs, kf_arr)

    def global_bundle_adjustment(self) -> None:
        """Every keyframe and every point seen twice, the first keyframe fixed
        (:func:`.full_bundle.full_bundle_adjust`, gtsam), after a loop correction (ORB-SLAM2's
        global BA)."""
        cams = self._store.live_keyframe_ids()
        ids = np.flatnonzero(~self._store.points.bad)
        ids = ids[self._store.n_observations(ids) >= 2].astype(np.int64)
        if len(cams) < 2 or len(ids) == 0:
            return
        obs, kf_arr = self._observations(cams, ids)
        result = full_bundle_adjust(
            self._cameras(cams),
            self._store.points.xyz[ids],
            obs,
            calibration=self.calibration,
            scale_factor=self._store.scale_factor,
            factors=self._pose_factors(cams),
        )
        self.n_global_ba += 1
        self._apply_bundle(result, cams[1:], ids, obs, kf_arr, first=1)

    def _cameras(self, cams: list[int]) -> NDArray[np.float64]:
        """``T_cam_map`` (N, 4, 4) of the keyframes ``cams``."""
        return np.array([invert_pose(self._store.keyframes[k].T_map_cam) for k in cams])

    def _observations(
        self, cams: list[int], ids: NDArray[np.int64]
    ) -> tuple[Observations, NDArray[np.int64]]:
        """The observations of points ``ids`` by keyframes ``cams`` (camera and point indices
        into those lists) and each observation's keyframe id."""
        cam_index = {k: i for i, k in enumerate(cams)}
        pt_index = {pid: i for i, pid in enumerate(ids.tolist())}
        rows_cam, rows_pt, rows_kp = [], [], []
        for pid in ids.tolist():
            for k, kp in self._store.points.obs[pid].items():
                if k in cam_index:
                    rows_cam.append(cam_index[k])
                    rows_pt.append(pt_index[pid])
                    rows_kp.append(kp)
        cam_arr = np.asarray(rows_cam, np.int64)
        kf_arr = np.asarray(cams, np.int64)[cam_arr]
        kp_arr = np.asarray(rows_kp, np.int64)
        uv = np.empty((len(kp_arr), 2))
        right = np.empty(len(kp_arr))
        octave = np.empty(len(kp_arr), np.int64)
        for k in cams:
            sel = kf_arr == k
            f = self._store.keyframes[k].features
            uv[sel] = f.keypoints_px[kp_arr[sel]]
            right[sel] = close_right_x(f)[kp_arr[sel]]
            octave[sel] = f.octaves[kp_arr[sel]]
        return Observations(cam_arr, np.asarray(rows_pt, np.int64), uv, right, octave), kf_arr

    def _apply_bundle(
        self,
        result: BundleResult,
        free: list[int],
        ids: NDArray[np.int64],
        obs: Observations,
        kf_arr: NDArray[np.int64],
        *,
        first: int = 0,
    ) -> None:
        """Write a bundle adjustment's poses (of the free keyframes, camera indices from
        ``first``) and points back; drop the observations it rejected and points left without
        any."""
        for i, k in enumerate(free, start=first):
            self._store.keyframes[k].T_map_cam = invert_pose(result.T_cam_map[i])
        self._store.points.xyz[ids] = result.points
        good = inlier_mask(
            result.T_cam_map, result.points, obs, self.calibration, self._store.scale_factor
        )
        for row in np.flatnonzero(~good).tolist():
            self._store.erase_observation(int(ids[obs.point[row]]), int(kf_arr[row]))
        self._store.mark_unobserved_bad(ids)
        self._store.update_points(ids)

    def _pose_factors(self, cams: list[int]) -> PoseFactors | None:
        """Floor prior and odometry factors between consecutive keyframes among ``cams`` (see
        :class:`MapperConfig`); ``None`` when neither applies."""
        c = self.config
        chain = [k for k in sorted(cams) if self._store.keyframes[k].T_odom_base is not None]
        pairs = [
            (a, b) for a, b in itertools.pairwise(chain) if self._store.previous_keyframe_id(b) == a
        ]
        if not c.floor and not pairs:
            return None
        index = {k: i for i, k in enumerate(cams)}
        motion = np.zeros((len(pairs), 3))
        for row, (a, b) in enumerate(pairs):
            Ta, Tb = self._store.keyframes[a].T_odom_base, self._store.keyframes[b].T_odom_base
            assert Ta is not None and Tb is not None
            motion[row] = planar_motion(
                np.array([Ta[:3, :3], Tb[:3, :3]]),
                np.array([Ta[:3, 3], Tb[:3, 3]]),
                np.array([0]),
                np.array([1]),
            )[0]
        distance = np.hypot(motion[:, 0], motion[:, 1])
        sigma_xy = c.odom_sigma_m + c.odom_sigma_fraction * distance
        sigma_yaw = c.odom_sigma_rad + c.odom_sigma_fraction * np.abs(motion[:, 2])
        return PoseFactors(
            T_base_cam=self.T_base_cam,
            floor_z_m=self._floor_z_m,
            floor_sigma_m=c.floor_sigma_m if c.floor else None,
            tilt_sigma_rad=c.tilt_sigma_rad,
            odom_first=np.array([index[a] for a, _ in pairs], dtype=np.int64),
            odom_second=np.array([index[b] for _, b in pairs], dtype=np.int64),
            odom_motion=motion,
            odom_sigma=np.column_stack([sigma_xy, sigma_xy, sigma_yaw]),
        )

    def _cull_keyframes(self, kf_id: int) -> list[int]:
        """Cull the keyframes covisible with ``kf_id`` that are redundant (:mod:`.culling`;
        never the first: it carries the map frame); their ids."""
        covisible = self._store.shared_counts(kf_id)
        candidates = sorted(k for k in covisible if k != 0 and not self._store.keyframes[k].bad)
        if not candidates:
            return []
        keyframe_points: dict[int, list[tuple[int, int]]] = {}
        observers: dict[int, dict[int, int]] = {}
        for k in candidates:
            f = self._store.keyframes[k].features
            ids = self._store.keyframes[k].point_ids
            close = np.flatnonzero((ids >= 0) & np.isfinite(f.depth_m))
            keyframe_points[k] = [(int(ids[i]), int(f.octaves[i])) for i in close]
            for pid, _ in keyframe_points[k]:
                if pid not in observers:
                    observers[pid] = {
                        o: int(self._store.keyframes[o].features.octaves[kp])
                        for o, kp in self._store.points.obs[pid].items()
                    }
        redundant = redundant_keyframes(
            candidates,
            keyframe_points,
            observers,
            redundancy_ratio=self.config.redundancy_ratio,
            min_other_observers=self.config.redundancy_observers,
        )
        for k in redundant:
            self._store.erase_keyframe(k)
        self.n_culled_keyframes += len(redundant)
        return redundant
