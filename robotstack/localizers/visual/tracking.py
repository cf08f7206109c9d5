"""The tracker (ORB-SLAM2's ``Tracking``), one for the mapper and the localizer: places each
frame in a map and, while mapping, decides whether it becomes a keyframe.

1. The pose is predicted by a constant-velocity motion model, scaled by the frame interval
   (the last motion times this interval over the last one, at most :data:`MAX_INTERVAL_RATIO`),
   or by the wheel odometry's relative motion when given.
2. The local map's points (those of the keyframes that share points with the last frame, plus
   the covisible neighbours of anchor keyframes: while mapping the last two keyframes, in
   localization the reference keyframe) are projected and matched on a grid
   (:mod:`.matching`); the pose is solved by PnP with RANSAC
   (:func:`.pose_solver.pnp_ransac`) and refined by motion-only bundle adjustment
   (:mod:`.pose_solver`: stereo residuals where the front end trusts the depth, monocular
   elsewhere, :func:`.model.close_right_x`), then the local map is searched again with the
   refined pose and the pose refined once more.
3. If that fails, or keeps fewer than ``motion_min_inlier_ratio`` of the last frame's inliers
   (a missed turn: for far points a sideways shift looks like one), the wide-baseline fallback
   (:meth:`Tracker._track_reference`) matches the frame by descriptor against the local map and
   lets several PnP hypotheses compete (the motion model's pose wins if it keeps more); with
   odometry, a frame vision cannot place keeps the odometry prediction.
4. Relocalization (:meth:`Tracker.relocalize`) places a frame without a prediction from the
   place index's candidate keyframes: P3P RANSAC on each candidate's matches, then the same
   refinement and local-map search.
5. Keyframe policy while mapping (ORB-SLAM2, stereo; :meth:`Tracker.need_keyframe`).

Localization mode (ORB-SLAM2's ``InformOnlyTracking``): the map is a loaded map
(:class:`.map_view.LoadedMapView`) instead of the mapper's store (:class:`.map_store.MapStore`);
the tracker then never writes to it (no found/visible counts), makes no keyframe decision, and
has no keyframe-stereo hypothesis in the fallback (a loaded map keeps only the keypoints that
observe a point). Placing and accepting a pose are separate steps (:meth:`Tracker.place`,
:meth:`Tracker.accept`) so that the localizer can refuse a pose by its own checks.

The tracker holds the motion state (last pose and stamp, velocity, last odometry pose, the
points the last frame tracked, the reference keyframe).

Frames: ``T_map_cam`` maps the camera optical frame into the map; ``T_base_cam`` is the camera
mount (camera optical to base_link); ``T_odom_base`` the odometry pose. Units: metres,
radians, pixels, nanoseconds.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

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
from robotstack.localizers.visual.map_view import LoadedMapView, TrackingMap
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
from robotstack.localizers.visual.place import PlaceCandidate
from robotstack.localizers.visual.pose_solver import PoseFit, pnp_ransac, refine_pose
from robotstack.stereo import StereoCalibration

if TYPE_CHECKING:  # the settings' type only: mapping imports this module
    from robotstack.localizers.visual.mapping import MapperConfig

#: The motion model extrapolates over at most this many last frame intervals.
MAX_INTERVAL_RATIO = 3.0

#: Rounds of the χ² gate in the motion model's pose optimisation (the local-map search and
#: refinement that follow it drop what two rounds leave).
MOTION_ROUNDS = 2


@dataclass(frozen=True)
class Placement:
    """A tracked pose: ``T_map_cam``, the inlier keypoints and their map points, the last
    refinement (its ``inliers`` mask is over that refinement's matches, of which ``keypoints``
    are the inliers), how it was found (``"motion"``, ``"keyframe"``: the wide-baseline
    fallback, ``"odometry"``: the odometry prediction alone, ``"relocalization"``) and the
    prediction it started from (``None`` for a relocalization)."""

    T_map_cam: Matrix4
    keypoints: NDArray[np.int64]
    points: NDArray[np.int64]
    fit: PoseFit | None
    method: str = ""
    prediction: Matrix4 | None = None


class Tracker:
    """Tracks frames against ``store`` (see the module docstring): the mapper's
    :class:`.map_store.MapStore`, or a :class:`.map_view.LoadedMapView` for localization only.
    ``calibration``: rectified intrinsics; ``T_base_cam``: camera mount; ``floor_z_m``:
    base_link height of the floor plane in the map (used with ``config.floor``).
    ``stage_timer``, when given (e.g. ``time.thread_time_ns`` in a benchmark), times the
    projection searches and the PnP/refinement into :attr:`stage_ns`; the tracker itself reads
    no clock."""

    def __init__(
        self,
        store: MapStore | LoadedMapView,
        config: MapperConfig,
        *,
        calibration: StereoCalibration,
        T_base_cam: Matrix4,
        floor_z_m: float = 0.0,
        stage_timer: Callable[[], int] | None = None,
    ) -> None:
        self._map: TrackingMap = store
        #: The mapper's store; ``None`` in localization mode (the map is never written).
        self._store = store if isinstance(store, MapStore) else None
        self.config = config
        self.calibration = calibration
        self.T_base_cam = T_base_cam
        self.T_cam_base = invert_pose(T_base_cam)
        self._floor_z_m = floor_z_m
        self._timer = stage_timer
        self.stage_ns: dict[str, int] = {}
        self._last_T: Matrix4 | None = None
        self._last_stamp_ns: int | None = None
        self._last_dt_ns: int | None = None
        self._velocity: Matrix4 | None = None
        self._last_points: NDArray[np.int64] = np.zeros(0, np.int64)
        self._last_inliers = 0
        self._last_odom: Matrix4 | None = None
        self._frames_since_keyframe = 0
        self._ref_kf = 0

    @property
    def localization_only(self) -> bool:
        """Whether the map is a loaded one, never written (ORB-SLAM2's localization mode)."""
        return self._store is None

    @property
    def has_pose(self) -> bool:
        """Whether there is a last pose to predict from (not lost)."""
        return self._last_T is not None

    def start(self, kf: Keyframe, T_odom_base: Matrix4 | None) -> None:
        """Start from the first keyframe ``kf`` (its points created)."""
        self._last_T = kf.T_map_cam
        self._last_stamp_ns = kf.features.stamp_ns
        self._last_odom = T_odom_base
        self._last_points = kf.point_ids[kf.point_ids >= 0]
        self._frames_since_keyframe = 0

    def start_at(self, T_map_cam: Matrix4, kf_id: int) -> None:
        """Track on from a given pose near keyframe ``kf_id`` (its points seed the local map),
        without a velocity."""
        self.lose()
        self._last_T = T_map_cam.copy()
        ids = self._map.keyframe_point_ids(kf_id)
        self._last_points = ids[ids >= 0]
        self._ref_kf = kf_id

    def lose(self) -> None:
        """Forget the motion state (the next frame needs a relocalization or a start)."""
        self._last_T = None
        self._last_stamp_ns = None
        self._last_dt_ns = None
        self._velocity = None
        self._last_points = np.zeros(0, np.int64)
        self._last_inliers = 0
        self._last_odom = None

    def track(self, features: StereoFeatures, T_odom_base: Matrix4 | None) -> Placement | None:
        """Place a frame and accept its pose (:meth:`place`, :meth:`accept`; with
        ``config.floor`` on the floor plane), or ``None`` when it cannot be placed (the motion
        state is then left as it was). ``T_odom_base``: odometry pose at the frame's stamp."""
        placed = self.place(features, features.stamp_ns, T_odom_base)
        if placed is None:
            return None
        if self.config.floor:
            placed = replace(placed, T_map_cam=self._on_floor(placed.T_map_cam))
        self.accept(placed, features.stamp_ns, T_odom_base)
        return placed

    def place(
        self, features: StereoFeatures, stamp_ns: int, T_odom_base: Matrix4 | None = None
    ) -> Placement | None:
        """The frame's placement from the motion state (steps 1-3 of the module docstring),
        without accepting it, or ``None``."""
        assert self._last_T is not None, "place needs a start, a relocalization or a pose"
        prediction = self._predict(stamp_ns, T_odom_base)
        placed = self._place(
            features, prediction, odometry=T_odom_base is not None and self._last_odom is not None
        )
        return None if placed is None else replace(placed, prediction=prediction)

    def accept(self, placed: Placement, stamp_ns: int, T_odom_base: Matrix4 | None = None) -> None:
        """Take ``placed`` as the frame's pose: the motion model's velocity and interval are
        updated from the last pose (none when there was none: lost before, or a start at a
        pose; a relocalization right after a tracked frame keeps the motion since it)."""
        T_map_cam = placed.T_map_cam
        if self._last_T is not None and self._last_stamp_ns is not None:
            self._velocity = invert_pose(self._last_T) @ T_map_cam
            self._last_dt_ns = stamp_ns - self._last_stamp_ns
        else:
            self._velocity, self._last_dt_ns = None, None
        self._last_odom = T_odom_base
        self._last_T = T_map_cam
        self._last_stamp_ns = stamp_ns
        self._last_points = placed.points
        self._last_inliers = len(placed.points)
        self._frames_since_keyframe += 1

    def keyframe_inserted(self, kf: Keyframe, culled: list[int]) -> Matrix4:
        """The tracked frame became keyframe ``kf`` (local mapping done, ``culled`` keyframes
        removed): track on from its optimised pose and points; that pose."""
        self._last_T = kf.T_map_cam.copy()
        self._last_points = kf.point_ids[kf.point_ids >= 0]
        self._frames_since_keyframe = 0
        if self._ref_kf in culled:
            self._ref_kf = kf.rank
        return self._last_T

    def _predict(self, stamp_ns: int, T_odom_base: Matrix4 | None) -> Matrix4:
        """Predicted ``T_map_cam``: the odometry's base_link motion since the last frame when
        both stamps have an odometry pose, else the constant-velocity model scaled by the
        frame interval."""
        assert self._last_T is not None
        if T_odom_base is not None and self._last_odom is not None:
            base_motion = invert_pose(self._last_odom) @ T_odom_base
            return self._last_T @ self.T_cam_base @ base_motion @ self.T_base_cam
        if self._velocity is None or self._last_stamp_ns is None or not self._last_dt_ns:
            return self._last_T
        if stamp_ns - self._last_stamp_ns == self._last_dt_ns:
            return self._last_T @ self._velocity  # a steady frame rate: the motion as it was
        ratio = (stamp_ns - self._last_stamp_ns) / self._last_dt_ns
        ratio = min(max(ratio, 0.0), MAX_INTERVAL_RATIO)
        step = np.eye(4)
        step[:3, :3] = rotvec_to_matrix(matrix_to_rotvec(self._velocity[:3, :3]) * ratio)
        step[:3, 3] = self._velocity[:3, 3] * ratio
        return self._last_T @ step

    def _tick(self) -> int:
        return self._timer() if self._timer is not None else 0

    def _tock(self, stage: str, start: int) -> None:
        if self._timer is not None:
            self.stage_ns[stage] = self.stage_ns.get(stage, 0) + self._timer() - start

    def _place(
        self, features: StereoFeatures, prediction: Matrix4, *, odometry: bool
    ) -> Placement | None:
        """Place the frame (see the module docstring); with ``odometry`` (the prediction is the
        wheel odometry's), a frame vision cannot place keeps the prediction and the map
        points found around it; ``None`` when it cannot be placed."""
        local = self._local_points(self._last_points)
        result = self._track_by_projection(features, local, prediction)
        if self._store is None:  # localization: a failed motion model goes to relocalization
            return None if result is None else replace(result, method="motion")
        if (
            result is not None
            and len(result.points) >= self.config.motion_min_inlier_ratio * self._last_inliers
        ):
            return replace(result, method="motion")
        reference = self._track_reference(features, local, prediction)
        if result is not None and (
            reference is None or len(reference.points) <= len(result.points)
        ):
            return replace(result, method="motion")
        if reference is not None:
            return replace(reference, method="keyframe")
        if odometry:
            kp, pt = self._search_local(features, local, prediction, self.config.local_radius_px)
            return Placement(prediction, kp, pt, None, "odometry")
        return None

    def _local_points(self, seed: NDArray[np.int64]) -> NDArray[np.int64]:
        """Point ids of the local map around the points ``seed`` (ORB-SLAM2's
        ``UpdateLocalKeyFrames``; a keyframe gets a vote for each seed point it observes, the
        most voted becomes the reference keyframe):

        - while mapping, the ``local_map_keyframes`` keyframes with most votes, each anchor
          keyframe (the last two keyframes: one placed by odometry alone may share no points
          with the map, and tracking must find the older points again) getting one vote more
          and its covisible neighbours as many as the points they share with it;
        - in localization, the ``local_map_keyframes`` most voted keyframes and the as many
          best covisible neighbours of the reference keyframe (ORB-SLAM2 adds the neighbours
          of every keyframe the frame sees; one keyframe's bounds the cost per frame)."""
        votes = self._map.keyframe_votes(seed)
        n = self.config.local_map_keyframes
        if self._store is None:
            kfs = [kf for kf, _ in votes.most_common(n)]
            if kfs:
                seen = set(kfs)
                kfs += [kf for kf, _ in self._map.covisible(kfs[0], n) if kf not in seen]
        else:
            for k in self._mapping_anchors(self._store):
                votes[k] += 1
                for kf, shared in self._map.covisible(k, n):
                    votes[kf] += shared
            kfs = [kf for kf, _ in votes.most_common(n)]
        if not kfs:
            return np.zeros(0, np.int64)
        self._ref_kf = kfs[0]
        ids = np.concatenate([self._map.keyframe_point_ids(k) for k in kfs])
        ids = np.unique(ids[ids >= 0])
        return np.asarray(ids[~self._map.points.bad[ids]], dtype=np.int64)

    @staticmethod
    def _mapping_anchors(store: MapStore) -> list[int]:
        """The last two keyframes (one while the map has one)."""
        last_kf = store.last_keyframe_id()
        previous = store.previous_keyframe_id(last_kf)
        return [last_kf] if previous is None else [last_kf, previous]

    def _search_local(
        self,
        features: StereoFeatures,
        local: NDArray[np.int64],
        T_map_cam: Matrix4,
        radius_px: float,
        *,
        count_visible: bool = False,
        octave_range: tuple[int, int] = (-1, 1),
    ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Project the ``local`` points with ``T_map_cam`` and match them within
        ``radius_px``: the matched keypoints and point ids (``count_visible``, while mapping:
        count the frame as one that should see the points in view)."""
        start = self._tick()
        pts = self._map.points
        vis, matches = search_by_projection(
            features,
            invert_pose(T_map_cam),
            xyz_map=pts.xyz[local],
            normals_map=pts.normal[local],
            min_distance_m=pts.min_dist[local],
            max_distance_m=pts.max_dist[local],
            descriptors=pts.desc[local],
            scale_factor=self._map.scale_factor,
            n_levels=self.config.n_levels,
            radius_px=radius_px,
            octave_range=octave_range,
        )
        ids = local[vis.index]
        if count_visible and self._store is not None:
            self._store.points.visible[ids] += 1
        self._tock("projection_match", start)
        return matches.keypoints.astype(np.int64), ids[matches.rows]

    def _track_by_projection(
        self,
        features: StereoFeatures,
        local: NDArray[np.int64],
        prediction: Matrix4,
    ) -> Placement | None:
        """ORB-SLAM2's ``TrackWithMotionModel`` then ``TrackLocalMap``: the ``local`` points
        are matched around the prediction (``motion_radius_px``, twice that when fewer than
        ``min_matches`` match) and the pose is solved on those matches: without
        ``motion_pnp_ransac`` (localization, as ORB-SLAM2) by motion-only BA from the
        prediction (:data:`MOTION_ROUNDS` rounds of its χ² gate drop the outliers), with it
        (mapping) by PnP RANSAC from the prediction and motion-only BA (:meth:`solve_pnp`).
        With ``min_pnp_inliers`` inliers after RANSAC, ``min_inliers`` without it (from a
        prediction 1 m off, KITTI's second frame after a relocalization without a velocity,
        the optimisation kept 32 matches at a pose 0.7 m off that the local-map search then
        confirmed), the local map (without RANSAC: the one of the keyframes that observe the
        inliers, ORB-SLAM2's ``UpdateLocalMap``; with it: ``local``, measured better for the
        mapper on KITTI) is searched around that pose and the pose refined
        (:meth:`refine_with_local_map`)."""
        kp, pt = self._search_local(features, local, prediction, self.config.motion_radius_px)
        if len(kp) < self.config.min_matches:
            kp, pt = self._search_local(
                features, local, prediction, 2.0 * self.config.motion_radius_px
            )
        if len(kp) < self.config.min_matches:
            return None
        if self.config.motion_pnp_ransac:
            pose = self.solve_pnp(features, kp, pt, prediction)
            if pose is None:
                return None
            return self.refine_with_local_map(features, local, pose)
        start = invert_pose(prediction)
        # back onto SO(3): without RANSAC's fresh rotation each frame, the products of the last
        # pose and the velocity would double a rounding error frame after frame
        start[:3, :3] = rotvec_to_matrix(matrix_to_rotvec(start[:3, :3]))
        fit = self._optimize(features, kp, pt, start, rounds=MOTION_ROUNDS)
        if np.count_nonzero(fit.inliers) < self.config.min_inliers:
            return None  # the prediction was off: relocalization checks a pose more strictly
        local = self._local_points(pt[fit.inliers])
        return self.refine_with_local_map(features, local, invert_pose(fit.T_cam_map))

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
        pts = self._map.points
        hypotheses = [prediction]
        candidates = nearest_two(features.descriptors, pts.desc[local])  # once for every ratio
        for ratio in c.reference_ratios:
            m = best_unique(*candidates, max_hamming=HAMMING_LOW, ratio=ratio)
            if len(m) < c.min_matches:
                continue
            kp, pt = m.rows.astype(np.int64), local[m.keypoints]
            fit = self._optimize(features, kp, pt, invert_pose(prediction))
            if np.count_nonzero(fit.inliers) >= c.min_pnp_inliers:
                hypotheses.append(invert_pose(fit.T_cam_map))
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
        """While mapping, ``T_map_cam`` from PnP RANSAC on the frame's descriptor matches to
        the last keyframe's stereo keypoints at any depth (their positions from the keyframe's
        pose and disparity), or ``None`` (always in localization: a loaded map keeps only the
        keypoints with a point).

        The map holds only the points within ``max_point_depth_baselines``; outdoors most
        stereo matches lie beyond (KITTI's first frame: 172 of 962 within 40 baselines), and
        after a large motion the few near ones are too few for a hypothesis. Far points fix
        the rotation and, with the near ones, the translation well enough for the guided
        searches against the map to converge."""
        if self._store is None:
            return None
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
            fit = self._optimize(features, kp, pt, invert_pose(T_map_cam))
            T_map_cam = invert_pose(fit.T_cam_map)
            n_good = int(np.count_nonzero(fit.inliers))
        return T_map_cam, n_good

    def _pnp(
        self,
        uv_px: NDArray[np.float32],
        xyz_map: NDArray[np.float64],
        *,
        iterations: int,
        guess: Matrix4 | None = None,
        p3p: bool = False,
    ) -> tuple[Matrix4, NDArray[np.intp]] | None:
        """``T_map_cam`` of PnP with RANSAC (:func:`.pose_solver.pnp_ransac`: EPnP minimal
        sets, with ``p3p`` P3P ones, or the iterative solver from ``guess``) on matched pixels
        (N, 2) and map positions (N, 3, m) and its inliers (indices into the N), or ``None``
        below ``min_pnp_inliers`` inliers."""
        start = self._tick()
        found = pnp_ransac(
            xyz_map,
            uv_px,
            self.calibration.K,
            iterations=iterations,
            reprojection_px=self.config.pnp_reprojection_px,
            min_inliers=self.config.min_pnp_inliers,
            guess=None if guess is None else invert_pose(guess),
            p3p=p3p,
        )
        self._tock("pnp", start)
        return None if found is None else (invert_pose(found[0]), found[1])

    def _pnp_hypothesis(
        self,
        uv_px: NDArray[np.float32],
        xyz_map: NDArray[np.float64],
        *,
        iterations: int,
        guess: Matrix4 | None = None,
    ) -> Matrix4 | None:
        """The pose of :meth:`_pnp`, or ``None``."""
        found = self._pnp(uv_px, xyz_map, iterations=iterations, guess=guess)
        return None if found is None else found[0]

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
            self._map.points.xyz[pt],
            iterations=self.config.pnp_iterations,
            guess=guess,
        )
        if pose is None:
            return None
        fit = self._optimize(features, kp, pt, invert_pose(pose))
        if np.count_nonzero(fit.inliers) < self.config.min_pnp_inliers:
            return None
        return invert_pose(fit.T_cam_map)

    def _optimize(
        self,
        features: StereoFeatures,
        kp: NDArray[np.int64],
        pt: NDArray[np.int64],
        T_cam_map: Matrix4,
        *,
        rounds: int = 4,
    ) -> PoseFit:
        """Motion-only bundle adjustment (:func:`.pose_solver.refine_pose`, ``rounds`` of its
        χ² gate)."""
        start = self._tick()
        fit = refine_pose(
            T_cam_map,
            self._map.points.xyz[pt],
            features.keypoints_px[kp].astype(np.float64),
            close_right_x(features)[kp],
            features.octaves[kp],
            calibration=self.calibration,
            scale_factor=self._map.scale_factor,
            rounds=rounds,
        )
        self._tock("pnp", start)
        return fit

    def refine_with_local_map(
        self,
        features: StereoFeatures,
        local: NDArray[np.int64],
        T_map_cam: Matrix4,
    ) -> Placement | None:
        """Search the ``local`` points around ``T_map_cam`` and refine the pose on the matches:
        the placement (while mapping, the inliers' found counts raised), or ``None`` below
        ``min_inliers``."""
        kp, pt = self._search_local(
            features,
            local,
            T_map_cam,
            self.config.local_radius_px,
            count_visible=True,
            octave_range=self.config.local_octave_range,
        )
        if len(kp) < self.config.min_inliers:
            return None
        fit = self._optimize(features, kp, pt, invert_pose(T_map_cam))
        good = fit.inliers
        if np.count_nonzero(good) < self.config.min_inliers:
            return None
        kp, pt = kp[good], pt[good]
        if self._store is not None:
            self._store.points.found[pt] += 1
        return Placement(invert_pose(fit.T_cam_map), kp, pt, fit)

    def relocalize(
        self, features: StereoFeatures, candidates: list[PlaceCandidate], *, wanted_inliers: int
    ) -> list[Placement]:
        """Relocalization (ORB-SLAM2's ``Relocalization``): for each place-index candidate
        keyframe, PnP RANSAC on its descriptor matches (``reference_pnp_iterations``; P3P
        minimal sets: against EPnP's sets of 5 at HD720 a failing candidate's 200 iterations
        cost 3.5-4 ms instead of 11.5 ms, and a weak one's pose is drawn more often) and
        motion-only BA on the RANSAC inliers only (descriptor matches carry many outliers,
        which would pull the robust refinement: KITTI's first odd frame in the even-frame map,
        0.03 m from RANSAC, went to 0.56 m refined on all matches), then the local map around
        the candidate's points is searched and the pose refined
        (:meth:`refine_with_local_map`); below ``wanted_inliers`` (what the caller will
        accept), once more from the refined pose (as ORB-SLAM2 searches again below 50: at
        HD720, KITTI's third odd frame in the even-frame map went from 49 to 50 inliers). Every
        candidate that reaches ``min_inliers`` is returned: choosing among them (support,
        agreement) is the caller's."""
        placed: list[Placement] = []
        for candidate in candidates:
            kp = candidate.keypoints.astype(np.int64)
            pt = candidate.points.astype(np.int64)
            if len(kp) < self.config.min_matches:
                continue
            found = self._pnp(
                features.keypoints_px[kp],
                self._map.points.xyz[pt],
                iterations=self.config.reference_pnp_iterations,
                p3p=True,
            )
            if found is None:
                continue
            pose, inliers = found
            fit = self._optimize(features, kp[inliers], pt[inliers], invert_pose(pose))
            if np.count_nonzero(fit.inliers) < self.config.min_pnp_inliers:
                continue
            local = self._local_points(np.unique(pt[inliers][fit.inliers]))
            refined = self.refine_with_local_map(features, local, invert_pose(fit.T_cam_map))
            if refined is not None and len(refined.points) < wanted_inliers:
                again = self.refine_with_local_map(
                    features, self._local_points(refined.points), refined.T_map_cam
                )
                if again is not None and len(again.points) > len(refined.points):
                    refined = again
            if refined is not None:
                placed.append(replace(refined, method="relocalization"))
        return placed

    def _tracked_in_keyframe(self, store: MapStore, kf_id: int) -> int:
        """Points of keyframe ``kf_id`` that count as tracked: observed by ORB-SLAM2's 3
        keyframes, a stereo observation counting 2 (so 2 keyframes; 1 while the map has at
        most 2 keyframes)."""
        ids = store.keyframes[kf_id].point_ids
        ids = ids[ids >= 0]
        ids = ids[~store.points.bad[ids]]
        n_obs = store.n_observations(ids)
        return int(np.count_nonzero(n_obs >= (1 if store.n_keyframes <= 2 else 2)))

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
        store = self._store
        assert store is not None, "no keyframe decision in localization mode"
        if self._frames_since_keyframe < c.min_frames_between_keyframes:
            return False
        tracked = len(matched_pt)
        ref_tracked = self._tracked_in_keyframe(store, self._ref_kf)
        close = features.depth_m < c.close_depth_baselines * self.calibration.baseline_m
        is_matched = np.zeros(len(features), dtype=bool)
        is_matched[matched_kp] = True
        tracked_close = int(np.count_nonzero(close & is_matched))
        untracked_close = int(np.count_nonzero(close & ~is_matched))
        need_close = tracked_close < c.close_tracked_min and untracked_close > c.close_untracked_min
        starving = tracked < c.keyframe_min_tracked
        weak = tracked < c.keyframe_tracked_ratio * ref_tracked or need_close or starving
        timed_out = self._frames_since_keyframe >= c.max_frames_between_keyframes
        last = store.keyframes[store.last_keyframe_id()].T_map_cam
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
