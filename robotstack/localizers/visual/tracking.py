"""The mapper's tracker (ORB-SLAM2's ``Tracking``, mapper side): places each frame in the map
being built (:mod:`.map_store`) and decides whether it becomes a keyframe.

1. The pose is predicted by a constant-velocity motion model, or by the wheel odometry's
   relative motion when given.
2. The local map's points (those of the keyframes that share points with the last frame and
   of the last two keyframes' best covisible neighbours) are projected and matched on a grid
   (:mod:`.matching`); the pose is solved by PnP with RANSAC (``cv2.solvePnPRansac``) and
   refined by motion-only bundle adjustment (:mod:`.pose_solver`: stereo residuals where the
   front end trusts the depth, monocular elsewhere, :func:`.model.close_right_x`), then
   the local map is searched again with the refined pose and the pose refined once more.
3. If that fails, or keeps fewer than half of the last frame's inliers (a missed turn: for
   far points a sideways shift looks like one), the wide-baseline fallback
   (:meth:`Tracker._track_reference`) matches the frame by descriptor against the local map and
   lets several PnP hypotheses compete (the motion model's pose wins if it keeps more); with
   odometry, a frame vision cannot place keeps the odometry prediction.
4. Keyframe policy (ORB-SLAM2, stereo; :meth:`Tracker.need_keyframe`).

The tracker holds the motion state (last pose, velocity, last odometry pose, the points the
last frame tracked, the reference keyframe); it counts found/visible frames on the map points
but adds no observations (that is :mod:`.local_mapping`'s).

Frames: ``T_map_cam`` maps the camera optical frame into the map; ``T_base_cam`` is the camera
mount (camera optical to base_link); ``T_odom_base`` the odometry pose. Units: metres,
radians, pixels.
"""

from __future__ import annotations

from collections import Counter
from typing import TYPE_CHECKING

import cv2
import numpy as np
from numpy.typing import NDArray

from robotstack.localizers.visual.bundle import base_poses
from robotstack.localizers.visual.geometry3d import (
    Matrix4,
    invert_pose,
    matrix_to_rotvec,
    rotation_angle,
    rotvec_to_matrix,
    transform_points,
    yaw_pose,
)
from robotstack.localizers.visual.map_store import Keyframe, MapStore
from robotstack.localizers.visual.matching import (
    HAMMING_LOW,
    best_unique,
    nearest_two,
    search_by_projection,
)
from robotstack.localizers.visual.model import (
    StereoFeatures,
    camera_points,
    close_right_x,
    disparity_depth_m,
)
from robotstack.localizers.visual.pose_solver import refine_pose
from robotstack.stereo import StereoCalibration

if TYPE_CHECKING:  # the settings' type only: mapping imports this module
    from robotstack.localizers.visual.mapping import MapperConfig

#: A tracked pose: ``T_map_cam``, the inlier keypoints and their map points.
Placement = tuple[Matrix4, NDArray[np.int64], NDArray[np.int64]]


class Tracker:
    """Tracks frames against ``store`` (see the module docstring). ``calibration``: rectified
    intrinsics; ``T_base_cam``: camera mount; ``floor_z_m``: base_link height of the floor
    plane in the map (used with ``config.floor``)."""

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
        self.T_cam_base = invert_pose(T_base_cam)
        self._floor_z_m = floor_z_m
        self._last_T: Matrix4 | None = None
        self._velocity: Matrix4 | None = None
        self._last_points: NDArray[np.int64] = np.zeros(0, np.int64)
        self._last_inliers = 0
        self._last_odom: Matrix4 | None = None
        self._frames_since_keyframe = 0
        self._ref_kf = 0

    def start(self, kf: Keyframe, T_odom_base: Matrix4 | None) -> None:
        """Start from the first keyframe ``kf`` (its points created)."""
        self._last_T = kf.T_map_cam
        self._last_odom = T_odom_base
        self._last_points = kf.point_ids[kf.point_ids >= 0]
        self._frames_since_keyframe = 0

    def track(
        self, features: StereoFeatures, T_odom_base: Matrix4 | None
    ) -> tuple[Matrix4, NDArray[np.int64], NDArray[np.int64], str] | None:
        """Place a frame: ``T_map_cam``, the inlier keypoints, their map points and the method
        (see :class:`~.mapping.TrackResult`), or ``None`` when it cannot be placed (the motion
        state is then left as it was). ``T_odom_base``: odometry pose at the frame's stamp."""
        prediction = self._predict(T_odom_base)
        placed = self._place(
            features, prediction, odometry=T_odom_base is not None and self._last_odom is not None
        )
        if placed is None:
            return None
        T_map_cam, matched_kp, matched_pt, method = placed
        if self.config.floor:
            T_map_cam = self._on_floor(T_map_cam)
        self._last_odom = T_odom_base
        self._velocity = invert_pose(self._last_T) @ T_map_cam if self._last_T is not None else None
        self._last_T = T_map_cam
        self._last_points = matched_pt
        self._last_inliers = len(matched_pt)
        self._frames_since_keyframe += 1
        return T_map_cam, matched_kp, matched_pt, method

    def keyframe_inserted(self, kf: Keyframe, culled: list[int]) -> Matrix4:
        """The tracked frame became keyframe ``kf`` (local mapping done, ``culled`` keyframes
        removed): track on from its optimised pose and points; that pose."""
        self._last_T = kf.T_map_cam.copy()
        self._last_points = kf.point_ids[kf.point_ids >= 0]
        self._frames_since_keyframe = 0
        if self._ref_kf in culled:
            self._ref_kf = kf.rank
        return self._last_T

    def _predict(self, T_odom_base: Matrix4 | None) -> Matrix4:
        """Predicted ``T_map_cam``: the odometry's base_link motion since the last frame when
        both stamps have an odometry pose, else the constant-velocity model."""
        assert self._last_T is not None
        if T_odom_base is not None and self._last_odom is not None:
            base_motion = invert_pose(self._last_odom) @ T_odom_base
            return self._last_T @ self.T_cam_base @ base_motion @ self.T_base_cam
        if self._velocity is not None:
            return self._last_T @ self._velocity
        return self._last_T

    def _place(
        self, features: StereoFeatures, prediction: Matrix4, *, odometry: bool
    ) -> tuple[Matrix4, NDArray[np.int64], NDArray[np.int64], str] | None:
        """Place the frame (see the module docstring); with ``odometry`` (the prediction is the
        wheel odometry's), a frame vision cannot place keeps the prediction and the map
        points found around it; ``None`` when it cannot be placed."""
        local = self._local_points()
        result = self._track_by_projection(features, local, prediction)
        if result is not None and len(result[1]) >= 0.5 * self._last_inliers:
            return (*result, "motion")
        reference = self._track_reference(features, local, prediction)
        if result is not None and (reference is None or len(reference[1]) <= len(result[1])):
            return (*result, "motion")
        result = reference
        if result is not None:
            return (*result, "keyframe")
        if odometry:
            kp, pt = self._search_local(features, local, prediction, self.config.local_radius_px)
            return prediction, kp, pt, "odometry"
        return None

    def _local_points(self) -> NDArray[np.int64]:
        """Point ids of the local map: keyframes sharing the last frame's points, plus the last
        two keyframes and their best covisible neighbours."""
        votes: Counter[int] = Counter()
        for pid in self._last_points:
            votes.update(self._store.points.obs[int(pid)].keys())
        last_kf = self._store.last_keyframe_id()
        # The keyframe before the last one too: a keyframe placed by odometry alone may share
        # no points with the map, and tracking must find the older points again.
        for k in (last_kf, self._store.previous_keyframe_id(last_kf)):
            if k is None:
                continue
            votes[k] += 1
            for kf, shared in self._store.covisible(k, self.config.local_map_keyframes):
                votes[kf] += shared
        kfs = [kf for kf, _ in votes.most_common(self.config.local_map_keyframes)]
        if kfs:
            self._ref_kf = kfs[0]
        ids = np.concatenate([self._store.keyframes[k].point_ids for k in kfs])
        ids = np.unique(ids[ids >= 0])
        return np.asarray(ids[~self._store.points.bad[ids]], dtype=np.int64)

    def _search_local(
        self,
        features: StereoFeatures,
        local: NDArray[np.int64],
        T_map_cam: Matrix4,
        radius_px: float,
        *,
        count_visible: bool = False,
    ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Project the ``local`` points with ``T_map_cam`` and match them within
        ``radius_px``: the matched keypoints and point ids (``count_visible``: count the frame
        as one that should see the points in view)."""
        pts = self._store.points
        vis, matches = search_by_projection(
            features,
            invert_pose(T_map_cam),
            xyz_map=pts.xyz[local],
            normals_map=pts.normal[local],
            min_distance_m=pts.min_dist[local],
            max_distance_m=pts.max_dist[local],
            descriptors=pts.desc[local],
            scale_factor=self._store.scale_factor,
            n_levels=self.config.n_levels,
            radius_px=radius_px,
        )
        ids = local[vis.index]
        if count_visible:
            pts.visible[ids] += 1
        return matches.keypoints.astype(np.int64), ids[matches.rows]

    def _track_by_projection(
        self,
        features: StereoFeatures,
        local: NDArray[np.int64],
        prediction: Matrix4,
    ) -> Placement | None:
        kp, pt = self._search_local(features, local, prediction, self.config.motion_radius_px)
        if len(kp) < self.config.min_matches:
            kp, pt = self._search_local(
                features, local, prediction, 2.0 * self.config.motion_radius_px
            )
        if len(kp) < self.config.min_matches:
            return None
        pose = self.solve_pnp(features, kp, pt, prediction)
        if pose is None:
            return None
        return self.refine_with_local_map(features, local, pose)

    def _track_reference(
        self, features: StereoFeatures, local: NDArray[np.int64], prediction: Matrix4
    ) -> Placement | None:
        """Wide-baseline fallback when the motion model fails (ORB-SLAM2's
        TrackReferenceKeyFrame, with PnP hypotheses in place of a bag-of-words search): the
        frame's descriptors are matched by brute force to the local map's points, each match
        set (ratio tests ``reference_ratios``) gives a PnP RANSAC hypothesis, the prediction is
        one more; each hypothesis converges by guided searches of shrinking radius
        (``reference_radii_px``) and pose refinement, and the one with most inliers wins.

        Far points dominate the matches after a large motion and constrain translation weakly
        (KITTI every 3rd frame: a 1 m lateral offset keeps 250 of 258 inliers), so no single
        hypothesis is trusted: the competition picks the one the most points agree with."""
        c = self.config
        pts = self._store.points
        hypotheses = [prediction]
        candidates = nearest_two(features.descriptors, pts.desc[local])  # once for every ratio
        for ratio in c.reference_ratios:
            m = best_unique(*candidates, max_hamming=HAMMING_LOW, ratio=ratio)
            if len(m) < c.min_matches:
                continue
            kp, pt = m.rows.astype(np.int64), local[m.keypoints]
            T_cam_map, good = self._optimize(features, kp, pt, invert_pose(prediction))
            if np.count_nonzero(good) >= c.min_pnp_inliers:
                hypotheses.append(invert_pose(T_cam_map))
            guess = self._pnp_hypothesis(
                features.keypoints_px[kp], pts.xyz[pt], iterations=c.reference_pnp_iterations
            )
            if guess is not None:
                hypotheses.append(guess)
        guess = self._keyframe_stereo_hypothesis(features, prediction)
        if guess is not None:
            hypotheses.append(guess)
        best: tuple[Matrix4, int] | None = None
        for T_map_cam in hypotheses:
            converged = self._converge(features, local, T_map_cam)
            if converged is not None and (best is None or converged[1] > best[1]):
                best = converged
        if best is None or best[1] < c.min_inliers:
            return None
        return self.refine_with_local_map(features, local, best[0])

    def _keyframe_stereo_hypothesis(
        self, features: StereoFeatures, prediction: Matrix4
    ) -> Matrix4 | None:
        """``T_map_cam`` from PnP RANSAC on the frame's descriptor matches to the last
        keyframe's stereo keypoints at any depth (their positions from the keyframe's pose and
        disparity), or ``None``.

        The map holds only the points within ``max_point_depth_baselines``; outdoors most
        stereo matches lie beyond (KITTI's first frame: 172 of 962 within 40 baselines), and
        after a large motion the few near ones are too few for a hypothesis. Far points fix
        the rotation and, with the near ones, the translation well enough for the guided
        searches against the map to converge."""
        keyframe = self._store.keyframes[self._store.last_keyframe_id()]
        kf = keyframe.features
        depth = disparity_depth_m(kf)
        stereo = np.flatnonzero(np.isfinite(depth))
        m = best_unique(
            *nearest_two(features.descriptors, kf.descriptors[stereo]),
            max_hamming=HAMMING_LOW,
            ratio=self.config.reference_ratios[-1],
        )
        if len(m) < self.config.min_matches:
            return None
        j = stereo[m.keypoints]
        return self._pnp_hypothesis(
            features.keypoints_px[m.rows],
            transform_points(keyframe.T_map_cam, camera_points(kf, j, depth[j])),
            iterations=self.config.reference_pnp_iterations,
            guess=prediction,
        )

    def _converge(
        self, features: StereoFeatures, local: NDArray[np.int64], T_map_cam: Matrix4
    ) -> tuple[Matrix4, int] | None:
        """Guided search and refinement over ``reference_radii_px``: the pose and its
        inlier count, or ``None`` when a search finds fewer than ``min_pnp_inliers``."""
        n_good = 0
        for radius in self.config.reference_radii_px:
            kp, pt = self._search_local(features, local, T_map_cam, radius)
            if len(kp) < self.config.min_pnp_inliers:
                return None
            T_cam_map, good = self._optimize(features, kp, pt, invert_pose(T_map_cam))
            T_map_cam = invert_pose(T_cam_map)
            n_good = int(np.count_nonzero(good))
        return T_map_cam, n_good

    def _pnp_hypothesis(
        self,
        uv_px: NDArray[np.float32],
        xyz_map: NDArray[np.float64],
        *,
        iterations: int,
        guess: Matrix4 | None = None,
    ) -> Matrix4 | None:
        """``T_map_cam`` of PnP with RANSAC (EPnP minimal sets, or the iterative solver from
        ``guess``) on matched pixels (N, 2) and map positions (N, 3, m), or ``None`` below
        ``min_pnp_inliers`` inliers."""
        if guess is None:
            rvec, tvec = np.zeros((3, 1)), np.zeros((3, 1))
            flags = cv2.SOLVEPNP_EPNP
        else:
            T_cam_map = invert_pose(guess)
            rvec = matrix_to_rotvec(T_cam_map[:3, :3]).reshape(3, 1)
            tvec = T_cam_map[:3, 3].reshape(3, 1).copy()
            flags = cv2.SOLVEPNP_ITERATIVE
        # RANSAC draws from the thread's OpenCV RNG: seeded, a frame's pose does not depend on
        # what ran before in this thread (other maps, earlier runs, test order)
        cv2.setRNGSeed(0)
        ok, rvec_out, tvec_out, inliers = cv2.solvePnPRansac(
            np.asarray(xyz_map, dtype=np.float64),
            np.asarray(uv_px, dtype=np.float64),
            self.calibration.K,
            None,
            rvec=rvec,
            tvec=tvec,
            useExtrinsicGuess=guess is not None,
            iterationsCount=iterations,
            reprojectionError=self.config.pnp_reprojection_px,
            confidence=0.999,
            flags=flags,
        )
        if not ok or inliers is None or len(inliers) < self.config.min_pnp_inliers:
            return None
        T = np.eye(4)
        T[:3, :3] = rotvec_to_matrix(np.asarray(rvec_out, dtype=np.float64).reshape(3))
        T[:3, 3] = np.asarray(tvec_out, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(T)):
            return None
        return invert_pose(T)

    def solve_pnp(
        self,
        features: StereoFeatures,
        kp: NDArray[np.int64],
        pt: NDArray[np.int64],
        guess: Matrix4,
    ) -> Matrix4 | None:
        """PnP with RANSAC from ``guess``, then motion-only BA on the whole match set (its
        gate decides the inliers); ``T_map_cam`` or ``None``."""
        pose = self._pnp_hypothesis(
            features.keypoints_px[kp],
            self._store.points.xyz[pt],
            iterations=self.config.pnp_iterations,
            guess=guess,
        )
        if pose is None:
            return None
        T, good = self._optimize(features, kp, pt, invert_pose(pose))
        if np.count_nonzero(good) < self.config.min_pnp_inliers:
            return None
        return invert_pose(T)

    def _optimize(
        self,
        features: StereoFeatures,
        kp: NDArray[np.int64],
        pt: NDArray[np.int64],
        T_cam_map: Matrix4,
    ) -> tuple[Matrix4, NDArray[np.bool_]]:
        """Motion-only bundle adjustment (:func:`.pose_solver.refine_pose`)."""
        fit = refine_pose(
            T_cam_map,
            self._store.points.xyz[pt],
            features.keypoints_px[kp].astype(np.float64),
            close_right_x(features)[kp],
            features.octaves[kp],
            calibration=self.calibration,
            scale_factor=self._store.scale_factor,
        )
        return fit.T_cam_map, fit.inliers

    def refine_with_local_map(
        self,
        features: StereoFeatures,
        local: NDArray[np.int64],
        T_map_cam: Matrix4,
    ) -> Placement | None:
        """Search the ``local`` points around ``T_map_cam`` and refine the pose on the matches:
        the pose, inlier keypoints and points (their found counts raised), or ``None`` below
        ``min_inliers``."""
        kp, pt = self._search_local(
            features, local, T_map_cam, self.config.local_radius_px, count_visible=True
        )
        if len(kp) < self.config.min_inliers:
            return None
        T_cam_map, good = self._optimize(features, kp, pt, invert_pose(T_map_cam))
        if np.count_nonzero(good) < self.config.min_inliers:
            return None
        kp, pt = kp[good], pt[good]
        self._store.points.found[pt] += 1
        return invert_pose(T_cam_map), kp, pt

    def _min_observations(self) -> int:
        """Keyframes a point needs to count as tracked (ORB-SLAM2's 3 observations, a stereo
        observation counting 2; 2 while the map has at most 2 keyframes)."""
        return 1 if self._store.n_keyframes <= 2 else 2

    def _tracked_in_keyframe(self, kf_id: int) -> int:
        ids = self._store.keyframes[kf_id].point_ids
        ids = ids[ids >= 0]
        ids = ids[~self._store.points.bad[ids]]
        n_obs = self._store.n_observations(ids)
        return int(np.count_nonzero(n_obs >= self._min_observations()))

    def need_keyframe(
        self,
        features: StereoFeatures,
        T_map_cam: Matrix4,
        matched_kp: NDArray[np.int64],
        matched_pt: NDArray[np.int64],
    ) -> bool:
        """Whether the frame tracked at ``T_map_cam`` (inliers ``matched_kp`` → ``matched_pt``)
        becomes a keyframe (ORB-SLAM2's stereo policy, see :class:`~.mapping.MapperConfig`):
        tracking is weak (below ``keyframe_tracked_ratio`` of the reference keyframe's tracked
        points or ``keyframe_min_tracked``, or few close stereo points tracked while many could
        be created) or ``max_frames_between_keyframes`` passed, and the camera moved enough
        since the last keyframe (unless tracking is starving)."""
        c = self.config
        if self._frames_since_keyframe < c.min_frames_between_keyframes:
            return False
        tracked = len(matched_pt)
        ref_tracked = self._tracked_in_keyframe(self._ref_kf)
        close = features.depth_m < c.close_depth_baselines * self.calibration.baseline_m
        is_matched = np.zeros(len(features), dtype=bool)
        is_matched[matched_kp] = True
        tracked_close = int(np.count_nonzero(close & is_matched))
        untracked_close = int(np.count_nonzero(close & ~is_matched))
        need_close = tracked_close < c.close_tracked_min and untracked_close > c.close_untracked_min
        starving = tracked < c.keyframe_min_tracked
        weak = tracked < c.keyframe_tracked_ratio * ref_tracked or need_close or starving
        timed_out = self._frames_since_keyframe >= c.max_frames_between_keyframes
        last = self._store.keyframes[self._store.last_keyframe_id()].T_map_cam
        moved = invert_pose(last) @ T_map_cam
        far_enough = (
            float(np.linalg.norm(moved[:3, 3])) >= c.min_keyframe_distance_m
            or rotation_angle(moved[:3, :3]) >= c.min_keyframe_angle_rad
        )
        return (weak or timed_out) and (far_enough or starving) and tracked > 15

    def _on_floor(self, T_map_cam: Matrix4) -> Matrix4:
        """``T_map_cam`` with its base_link moved onto the floor plane (x, y, yaw kept)."""
        R, p = base_poses(
            self.T_base_cam,
            invert_pose(T_map_cam)[None, :3, :3],
            invert_pose(T_map_cam)[None, :3, 3],
        )
        yaw = float(np.arctan2(R[0, 1, 0], R[0, 0, 0]))
        return yaw_pose(float(p[0, 0]), float(p[0, 1]), yaw, self._floor_z_m) @ self.T_base_cam
