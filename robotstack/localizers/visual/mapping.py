"""Stereo mapping: build a :class:`VisualMap` from a stream of :class:`StereoFeatures`.

ORB-SLAM2's tracking and local mapping, without loop closing:

1. The first frame with enough stereo depth becomes the first keyframe; its map points come
   from stereo depth. Its base_link pose is the map origin, or ``start_pose`` when given.
2. Each later frame: the pose is predicted by a constant-velocity motion model (or by the wheel
   odometry's relative motion, when given), the local map's points (those of the keyframes that
   share points with the last frame and the last keyframe's best covisible neighbours) are
   projected and matched on a grid (:mod:`.matching`), the pose is solved by PnP with RANSAC
   (``cv2.solvePnPRansac``) and refined by motion-only bundle adjustment, the local map is
   searched again with the refined pose and the pose refined once more. If that fails, the frame
   is matched by descriptor against the last keyframe and solved again; if that fails too the
   mapper raises :class:`TrackingLostError`.
3. Keyframe policy (ORB-SLAM2, stereo): a new keyframe when the tracked map points fall below
   ``keyframe_tracked_ratio`` of the reference keyframe's, or too few close stereo points are
   tracked while many could be created, or ``max_frames_between_keyframes`` frames passed.
   New map points come from the keyframe's unmatched stereo keypoints (descriptor, observation,
   viewing direction, scale-invariance distances ``dmax = dist * scale ** octave``,
   ``dmin = dmax / scale ** (n_levels - 1)``).
4. Local bundle adjustment (:mod:`.bundle`) over the new keyframe and its best covisible
   keyframes, with the keyframes outside the window that see the same points held fixed (and the
   first keyframe always fixed: it carries the map frame), then map point culling and redundant
   keyframe culling (:mod:`.culling`).

Frames (see :mod:`.model`): poses ``T_map_cam`` map the camera optical frame into the map;
``T_map_base = T_map_cam @ inv(T_base_cam)``. Units: metres, radians, pixels.
"""

from __future__ import annotations

import itertools
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from robotstack.errors import ConfigError, InputError
from robotstack.geometry import Pose2D, wrap_angles
from robotstack.localizers.visual.bundle import (
    BundleResult,
    Observations,
    PoseFactors,
    base_poses,
    bundle_adjust,
    inlier_mask,
    planar_motion,
)
from robotstack.localizers.visual.culling import recent_points_to_cull, redundant_keyframes
from robotstack.localizers.visual.frontend import hamming_rows
from robotstack.localizers.visual.full_bundle import full_bundle_adjust
from robotstack.localizers.visual.geometry3d import (
    Matrix4,
    check_pose,
    invert_pose,
    matrix_to_rotvec,
    rotation_angle,
    rotvec_to_matrix,
    transform_points,
    yaw_pose,
)
from robotstack.localizers.visual.loop_closing import (
    LoopConfig,
    LoopEdge,
    optimize_pose_graph,
    relative,
)
from robotstack.localizers.visual.matching import (
    HAMMING_LOW,
    match_descriptors,
    search_by_projection,
)
from robotstack.localizers.visual.model import StereoFeatures, VisualMap
from robotstack.localizers.visual.pose_solver import refine_pose
from robotstack.localizers.visual.posed_map import covisibility_edges
from robotstack.localizers.visual.runs import expand_runs
from robotstack.stereo import StereoCalibration
from robotstack.tum import Trajectory


class TrackingLostError(InputError):
    """The mapper could not place a frame in the map (the map would be wrong past it)."""


@dataclass(frozen=True)
class MapperConfig:
    """Settings of the mapper (ORB-SLAM2's values unless noted).

    - ``n_levels``: ORB pyramid levels of the features (for the distance range of points).
    - ``min_init_points``: stereo points the first keyframe needs.
    - ``min_new_points``/``max_point_depth_baselines``: far stereo matches become points until a
      keyframe has this many new points, up to this depth (baselines); ``max_new_points``: at
      most this many new points per keyframe after the first, closest first (map size).
    - ``motion_radius_px`` / ``local_radius_px``: guided search radius (px at octave 0, scaled by
      ``scale_factor ** octave``) after the motion prediction / after the first pose estimate.
    - ``min_matches``: matches needed to attempt PnP; ``min_pnp_inliers``: PnP inliers needed to
      go on to the local map search (ORB-SLAM2: 10); ``min_inliers``: inliers after the local
      map search to accept a pose (ORB-SLAM2: 30).
    - ``pnp_reprojection_px`` / ``pnp_iterations``: RANSAC gate (px) and iterations.
    - ``reference_ratios``, ``reference_radii_px``, ``reference_pnp_iterations``: the
      wide-baseline fallback (see :meth:`Mapper._track_reference`): ratio tests of its
      descriptor matches (one PnP hypothesis each), radii of its converging guided searches,
      RANSAC iterations.
    - ``local_map_keyframes``: keyframes whose points form the local map for tracking.
    - ``keyframe_tracked_ratio``: new keyframe below this fraction of the reference keyframe's
      tracked points; ``keyframe_min_tracked``: also below this many tracked points (our
      addition: with few stereo points, e.g. outdoors, the ratio test alone lets tracking starve
      before it asks for a keyframe); ``max_frames_between_keyframes``/
      ``min_frames_between_keyframes``.
    - ``min_keyframe_distance_m``/``min_keyframe_angle_rad``: a keyframe (unless tracking is
      starving) also needs the camera to have moved this far or turned this much since the last
      one (our addition: ORB-SLAM2 thins keyframes by its busy local-mapping thread; here it
      keeps the map below 3 MB per 100 m and local BA off most frames).
    - ``close_depth_baselines``: a stereo point is "close" below this depth (baselines);
      ``close_tracked_min``/``close_untracked_min``: the "few close points" test.
    - ``ba_window_keyframes``: keyframes optimised by local BA; ``ba_fixed_keyframes``: most
      keyframes held fixed around them; ``ba_max_evaluations``: solver budget per local BA.
    - ``fuse_keyframes``/``fuse_radius_px``/``fuse_ratio``: point fusion with the best
      covisible keyframes (:meth:`Mapper._fuse`; 0 turns it off), its search radius (px at
      octave 0) and ratio test (1: none, as ORB-SLAM2's Fuse).
    - ``cull_found_ratio``, ``cull_min_keyframes``: map point culling.
    - ``redundancy_ratio``, ``redundancy_observers``: keyframe culling.
    - ``floor``: the robot drives on one floor (our addition): base_link keeps the first
      keyframe's height and stays level, as a prior in local BA (``floor_sigma_m``,
      ``tilt_sigma_rad``) and by projecting every tracked pose onto that plane (yaw and x, y
      kept). Keeps the map gravity-aligned; off for cars on sloped roads (KITTI).
    - Wheel odometry (our addition; used when frames come with ``T_odom_base``): local BA adds
      a factor on the planar motion between consecutive keyframes with standard deviations
      ``odom_sigma_m + odom_sigma_fraction * distance`` (x, y) and ``odom_sigma_rad +
      odom_sigma_fraction * |dyaw|`` (yaw); a frame that vision cannot place is placed by the
      odometry prediction and becomes a keyframe (its new points let tracking resume), instead
      of stopping the map.
    - ``loop_closing`` (needs ``floor``): when the map is finished, keyframes that come back to
      a place mapped ``loop.min_rank_gap`` keyframes earlier are placed against the old
      keyframes' points (descriptor matching, PnP, refinement); those loop edges correct the
      keyframe chain by a planar pose graph (:mod:`.loop_closing`) and every point moves with
      its reference keyframe (the oldest that observes it).
    """

    n_levels: int = 8
    min_init_points: int = 50
    min_new_points: int = 300
    max_new_points: int = 250
    max_point_depth_baselines: float = 100.0
    motion_radius_px: float = 7.0
    local_radius_px: float = 3.0
    min_matches: int = 20
    min_pnp_inliers: int = 10
    min_inliers: int = 30
    pnp_reprojection_px: float = 3.0
    pnp_iterations: int = 100
    reference_ratios: tuple[float, ...] = (0.7, 0.8, 0.9)
    reference_radii_px: tuple[float, ...] = (15.0, 7.0, 3.0)
    reference_pnp_iterations: int = 500
    local_map_keyframes: int = 10
    keyframe_tracked_ratio: float = 0.9
    keyframe_min_tracked: int = 100
    min_keyframe_distance_m: float = 0.75
    min_keyframe_angle_rad: float = 0.25
    max_frames_between_keyframes: int = 15
    min_frames_between_keyframes: int = 0
    close_depth_baselines: float = 35.0
    close_tracked_min: int = 100
    close_untracked_min: int = 70
    ba_window_keyframes: int = 5
    ba_fixed_keyframes: int = 3
    ba_max_evaluations: int = 8
    fuse_keyframes: int = 10
    fuse_radius_px: float = 3.0
    fuse_ratio: float = 1.0
    cull_found_ratio: float = 0.25
    cull_min_keyframes: int = 2
    redundancy_ratio: float = 0.9
    redundancy_observers: int = 3
    floor: bool = False
    floor_sigma_m: float = 0.005
    tilt_sigma_rad: float = 0.002
    odom_sigma_m: float = 0.005
    odom_sigma_rad: float = 0.005
    odom_sigma_fraction: float = 0.01
    loop_closing: bool = False
    loop: LoopConfig = field(default_factory=LoopConfig)

    def __post_init__(self) -> None:
        checks = {
            "n_levels": 1 <= self.n_levels <= 16,
            "min_init_points": self.min_init_points >= 10,
            "min_new_points": self.min_new_points >= 0,
            "max_new_points": self.max_new_points >= 1,
            "max_point_depth_baselines": self.max_point_depth_baselines > 0,
            "motion_radius_px": self.motion_radius_px > 0,
            "local_radius_px": self.local_radius_px > 0,
            "min_matches": self.min_matches >= 6,
            "min_pnp_inliers": self.min_pnp_inliers >= 6,
            "min_inliers": self.min_inliers >= 6,
            "pnp_reprojection_px": self.pnp_reprojection_px > 0,
            "pnp_iterations": self.pnp_iterations >= 10,
            "reference_ratios": all(0.0 < r <= 1.0 for r in self.reference_ratios),
            "reference_radii_px": bool(self.reference_radii_px)
            and all(r > 0 for r in self.reference_radii_px),
            "reference_pnp_iterations": self.reference_pnp_iterations >= 10,
            "local_map_keyframes": self.local_map_keyframes >= 1,
            "keyframe_tracked_ratio": 0.0 < self.keyframe_tracked_ratio <= 1.0,
            "keyframe_min_tracked": self.keyframe_min_tracked >= 0,
            "min_keyframe_distance_m": self.min_keyframe_distance_m >= 0,
            "min_keyframe_angle_rad": self.min_keyframe_angle_rad >= 0,
            "max_frames_between_keyframes": self.max_frames_between_keyframes >= 1,
            "min_frames_between_keyframes": self.min_frames_between_keyframes >= 0,
            "close_depth_baselines": self.close_depth_baselines > 0,
            "ba_window_keyframes": self.ba_window_keyframes >= 1,
            "ba_fixed_keyframes": self.ba_fixed_keyframes >= 1,
            "ba_max_evaluations": self.ba_max_evaluations >= 1,
            "fuse_keyframes": self.fuse_keyframes >= 0,
            "fuse_radius_px": self.fuse_radius_px > 0,
            "fuse_ratio": 0.0 < self.fuse_ratio <= 1.0,
            "cull_found_ratio": 0.0 <= self.cull_found_ratio <= 1.0,
            "cull_min_keyframes": self.cull_min_keyframes >= 1,
            "redundancy_ratio": 0.0 < self.redundancy_ratio <= 1.0,
            "redundancy_observers": self.redundancy_observers >= 1,
            "floor_sigma_m": self.floor_sigma_m > 0,
            "tilt_sigma_rad": self.tilt_sigma_rad > 0,
            "odom_sigma_m": self.odom_sigma_m > 0,
            "odom_sigma_rad": self.odom_sigma_rad > 0,
            "odom_sigma_fraction": self.odom_sigma_fraction >= 0,
        }
        for name, ok in checks.items():
            if not ok:
                raise ConfigError(f"out of range: {getattr(self, name)!r}", field=name)
        if self.loop_closing and not self.floor:
            raise ConfigError("loop closing needs floor (its pose graph is planar)", field="loop")


@dataclass(frozen=True)
class TrackResult:
    """What the mapper did with one frame: its ``T_map_cam``, the inlier map points, how it was
    tracked (``"init"``, ``"motion"``, ``"keyframe"``: the wide-baseline fallback against the
    local map (ORB-SLAM2's TrackReferenceKeyFrame), or
    ``"odometry"``: placed by the wheel odometry's prediction alone), whether it
    became a keyframe, and how many keyframes local culling removed."""

    stamp_ns: int
    sequence: int
    T_map_cam: Matrix4
    n_inliers: int
    method: str
    keyframe: bool
    culled_keyframes: int = 0


@dataclass
class _Keyframe:
    features: StereoFeatures
    T_map_cam: Matrix4
    point_ids: NDArray[np.int64]
    rank: int
    T_odom_base: Matrix4 | None = None
    bad: bool = False


@dataclass
class _Points:
    """Growable map point store; ``obs[p]`` is ``{keyframe id: keypoint index}``."""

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


class Mapper:
    """Streaming stereo mapper: feed frames with :meth:`add`, get the map with :meth:`finish`.

    ``calibration``: rectified intrinsics of every frame; ``T_base_cam``: camera mount (4x4,
    camera optical → base_link); ``condition``: label stored in the map; ``start_pose``: planar
    base_link pose of the first keyframe in the map frame (default: the map frame is the first
    keyframe's base_link).
    """

    def __init__(
        self,
        *,
        calibration: StereoCalibration,
        T_base_cam: NDArray[np.float64],
        condition: str,
        start_pose: Pose2D | None = None,
        config: MapperConfig | None = None,
    ) -> None:
        self.calibration = calibration
        self.T_base_cam = check_pose(T_base_cam, source="mapper", field="T_base_cam")
        self.T_cam_base = invert_pose(self.T_base_cam)
        self.condition = condition
        self.config = config or MapperConfig()
        T_map_base0 = (
            yaw_pose(start_pose.x, start_pose.y, start_pose.yaw) if start_pose else np.eye(4)
        )
        self._T_map_cam0 = T_map_base0 @ self.T_base_cam
        self._floor_z_m = float(T_map_base0[2, 3])
        self._keyframes: list[_Keyframe] = []
        self._points = _Points()
        self._scale_factor = 1.2
        self._last_T: Matrix4 | None = None
        self._velocity: Matrix4 | None = None
        self._last_points: NDArray[np.int64] = np.zeros(0, np.int64)
        self._last_odom: Matrix4 | None = None
        self._frames_since_keyframe = 0
        self._ref_kf = 0
        self.frames_skipped_before_init = 0
        self.n_local_ba = 0
        self.n_culled_points = 0
        self.n_culled_keyframes = 0
        self.n_loops = 0
        self.n_fused = 0
        self.n_global_ba = 0

    # ------------------------------------------------------------------ public

    @property
    def n_keyframes(self) -> int:
        """Keyframes currently in the map (culled ones excluded)."""
        return sum(not kf.bad for kf in self._keyframes)

    @property
    def n_points(self) -> int:
        """Map points currently in the map (bad ones excluded)."""
        return int(np.count_nonzero(~self._points.bad))

    def add(self, features: StereoFeatures, T_odom_base: Matrix4 | None = None) -> TrackResult:
        """Track one frame, insert it as a keyframe if the policy asks for it.

        ``T_odom_base``: the wheel odometry pose at the frame's stamp (4x4, base_link → odom),
        used through its motion since the previous frame as the motion prior.
        Raises :class:`TrackingLostError` when the frame cannot be placed.
        """
        if features.calibration != self.calibration:
            raise InputError(
                "frame calibration differs from the mapper's",
                source=f"frame {features.sequence}",
                field="calibration",
            )
        self._scale_factor = features.scale_factor
        if not self._keyframes:
            return self._initialize(features, T_odom_base)
        prediction = self._predict(T_odom_base)
        T_map_cam, matched_kp, matched_pt, method = self._track(
            features, prediction, odometry=T_odom_base is not None and self._last_odom is not None
        )
        if self.config.floor:
            T_map_cam = self._on_floor(T_map_cam)
        self._last_odom = T_odom_base
        self._velocity = invert_pose(self._last_T) @ T_map_cam if self._last_T is not None else None
        self._last_T = T_map_cam
        self._last_points = matched_pt
        self._frames_since_keyframe += 1
        culled = 0
        inserted = method == "odometry" or self._need_keyframe(
            features, T_map_cam, matched_kp, matched_pt
        )
        if inserted:
            culled = self._insert_keyframe(features, T_map_cam, matched_kp, matched_pt, T_odom_base)
        return TrackResult(
            features.stamp_ns,
            features.sequence,
            self._last_T,
            len(matched_pt),
            method,
            inserted,
            culled,
        )

    def finish(self) -> VisualMap:
        """The map built so far (keyframes in driving order, points renumbered)."""
        if not self._keyframes:
            raise InputError("no frame had enough stereo depth to start a map", source="mapper")
        if self.config.loop_closing:
            self._close_loops()
        return self._export()

    # ------------------------------------------------------------------ tracking

    def _initialize(self, features: StereoFeatures, T_odom_base: Matrix4 | None) -> TrackResult:
        n_depth = int(np.count_nonzero(np.isfinite(features.depth_m)))
        if n_depth < self.config.min_init_points:
            self.frames_skipped_before_init += 1
            return TrackResult(
                features.stamp_ns, features.sequence, self._T_map_cam0, 0, "init", False
            )
        kf = self._new_keyframe(features, self._T_map_cam0, T_odom_base)
        self._create_points(kf, every_stereo_match=True)
        self._last_T = self._T_map_cam0
        self._last_odom = T_odom_base
        self._last_points = kf.point_ids[kf.point_ids >= 0]
        return TrackResult(
            features.stamp_ns, features.sequence, self._T_map_cam0, n_depth, "init", True
        )

    def _predict(self, T_odom_base: Matrix4 | None) -> Matrix4:
        assert self._last_T is not None
        if T_odom_base is not None and self._last_odom is not None:
            base_motion = invert_pose(self._last_odom) @ T_odom_base
            return self._last_T @ self.T_cam_base @ base_motion @ self.T_base_cam
        if self._velocity is not None:
            return self._last_T @ self._velocity
        return self._last_T

    def _track(
        self, features: StereoFeatures, prediction: Matrix4, *, odometry: bool
    ) -> tuple[Matrix4, NDArray[np.int64], NDArray[np.int64], str]:
        """Place the frame (see the module docstring); with ``odometry`` (the prediction is the
        wheel odometry's), a frame vision cannot place keeps the prediction and the map
        points found around it."""
        local = self._local_points()
        result = self._track_by_projection(features, local, prediction)
        if result is not None:
            return (*result, "motion")
        result = self._track_reference(features, local, prediction)
        if result is not None:
            return (*result, "keyframe")
        if odometry:
            kp, pt = self._search_local(features, local, prediction, self.config.local_radius_px)
            return prediction, kp, pt, "odometry"
        raise TrackingLostError(
            f"tracking lost: fewer than {self.config.min_inliers} inlier map points against the "
            f"local map and against the last keyframe (stamp {features.stamp_ns} ns)",
            source=f"frame {features.sequence}",
        )

    def _local_points(self) -> NDArray[np.int64]:
        """Point ids of the local map: keyframes sharing the last frame's points, plus the last
        two keyframes and their best covisible neighbours."""
        votes: Counter[int] = Counter()
        for pid in self._last_points:
            votes.update(self._points.obs[int(pid)].keys())
        last_kf = self._last_keyframe_id()
        # The keyframe before the last one too: a keyframe placed by odometry alone may share
        # no points with the map, and tracking must find the older points again.
        for k in (last_kf, self._previous_keyframe_id(last_kf)):
            if k is None:
                continue
            votes[k] += 1
            for kf, shared in self._covisible(k).most_common(self.config.local_map_keyframes):
                votes[kf] += shared
        kfs = [kf for kf, _ in votes.most_common(self.config.local_map_keyframes)]
        if kfs:
            self._ref_kf = kfs[0]
        ids = np.concatenate([self._keyframes[k].point_ids for k in kfs])
        ids = np.unique(ids[ids >= 0])
        return np.asarray(ids[~self._points.bad[ids]], dtype=np.int64)

    def _search_local(
        self,
        features: StereoFeatures,
        local: NDArray[np.int64],
        T_map_cam: Matrix4,
        radius_px: float,
        *,
        count_visible: bool = False,
    ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        pts = self._points
        vis, matches = search_by_projection(
            features,
            invert_pose(T_map_cam),
            xyz_map=pts.xyz[local],
            normals_map=pts.normal[local],
            min_distance_m=pts.min_dist[local],
            max_distance_m=pts.max_dist[local],
            descriptors=pts.desc[local],
            scale_factor=self._scale_factor,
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
    ) -> tuple[Matrix4, NDArray[np.int64], NDArray[np.int64]] | None:
        kp, pt = self._search_local(features, local, prediction, self.config.motion_radius_px)
        if len(kp) < self.config.min_matches:
            kp, pt = self._search_local(
                features, local, prediction, 2.0 * self.config.motion_radius_px
            )
        if len(kp) < self.config.min_matches:
            return None
        pose = self._solve_pnp(features, kp, pt, prediction)
        if pose is None:
            return None
        return self._refine_with_local_map(features, local, pose)

    def _track_reference(
        self, features: StereoFeatures, local: NDArray[np.int64], prediction: Matrix4
    ) -> tuple[Matrix4, NDArray[np.int64], NDArray[np.int64]] | None:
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
        pts = self._points
        hypotheses = [prediction]
        for ratio in c.reference_ratios:
            m = match_descriptors(
                features.descriptors, pts.desc[local], max_hamming=HAMMING_LOW, ratio=ratio
            )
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
        best: tuple[Matrix4, int] | None = None
        for T_map_cam in hypotheses:
            converged = self._converge(features, local, T_map_cam)
            if converged is not None and (best is None or converged[1] > best[1]):
                best = converged
        if best is None or best[1] < c.min_inliers:
            return None
        return self._refine_with_local_map(features, local, best[0])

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

    def _solve_pnp(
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
            self._points.xyz[pt],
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
            self._points.xyz[pt],
            features.keypoints_px[kp].astype(np.float64),
            _close_right_x(features)[kp],
            features.octaves[kp],
            calibration=self.calibration,
            scale_factor=self._scale_factor,
        )
        return fit.T_cam_map, fit.inliers

    def _refine_with_local_map(
        self,
        features: StereoFeatures,
        local: NDArray[np.int64],
        T_map_cam: Matrix4,
    ) -> tuple[Matrix4, NDArray[np.int64], NDArray[np.int64]] | None:
        kp, pt = self._search_local(
            features, local, T_map_cam, self.config.local_radius_px, count_visible=True
        )
        if len(kp) < self.config.min_inliers:
            return None
        T_cam_map, good = self._optimize(features, kp, pt, invert_pose(T_map_cam))
        if np.count_nonzero(good) < self.config.min_inliers:
            return None
        kp, pt = kp[good], pt[good]
        self._points.found[pt] += 1
        return invert_pose(T_cam_map), kp, pt

    # ------------------------------------------------------------------ keyframes

    def _last_keyframe_id(self) -> int:
        return max(i for i, kf in enumerate(self._keyframes) if not kf.bad)

    def _min_observations(self) -> int:
        """Keyframes a point needs to count as tracked (ORB-SLAM2's 3 observations, a stereo
        observation counting 2; 2 while the map has at most 2 keyframes)."""
        return 1 if self.n_keyframes <= 2 else 2

    def _tracked_in_keyframe(self, kf_id: int) -> int:
        ids = self._keyframes[kf_id].point_ids
        ids = ids[ids >= 0]
        ids = ids[~self._points.bad[ids]]
        n_obs = np.array([len(self._points.obs[int(p)]) for p in ids], dtype=np.int64)
        return int(np.count_nonzero(n_obs >= self._min_observations()))

    def _need_keyframe(
        self,
        features: StereoFeatures,
        T_map_cam: Matrix4,
        matched_kp: NDArray[np.int64],
        matched_pt: NDArray[np.int64],
    ) -> bool:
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
        last = self._keyframes[self._last_keyframe_id()].T_map_cam
        moved = invert_pose(last) @ T_map_cam
        far_enough = (
            float(np.linalg.norm(moved[:3, 3])) >= c.min_keyframe_distance_m
            or rotation_angle(moved[:3, :3]) >= c.min_keyframe_angle_rad
        )
        return (weak or timed_out) and (far_enough or starving) and tracked > 15

    def _new_keyframe(
        self, features: StereoFeatures, T_map_cam: Matrix4, T_odom_base: Matrix4 | None
    ) -> _Keyframe:
        kf = _Keyframe(
            features=features,
            T_map_cam=T_map_cam.copy(),
            point_ids=np.full(len(features), -1, dtype=np.int64),
            rank=len(self._keyframes),
            T_odom_base=T_odom_base,
        )
        self._keyframes.append(kf)
        self._frames_since_keyframe = 0
        return kf

    def _insert_keyframe(
        self,
        features: StereoFeatures,
        T_map_cam: Matrix4,
        matched_kp: NDArray[np.int64],
        matched_pt: NDArray[np.int64],
        T_odom_base: Matrix4 | None,
    ) -> int:
        kf = self._new_keyframe(features, T_map_cam, T_odom_base)
        kf_id = kf.rank
        kf.point_ids[matched_kp] = matched_pt
        for kp, pid in zip(matched_kp.tolist(), matched_pt.tolist(), strict=True):
            self._points.obs[pid][kf_id] = kp
        self._create_points(kf)
        self._update_points(np.unique(matched_pt))
        self._cull_points()
        self._fuse(kf_id)
        self._local_bundle_adjustment(kf_id)
        culled = self._cull_keyframes(kf_id)
        self._last_points = kf.point_ids[kf.point_ids >= 0]
        return culled

    def _create_points(self, kf: _Keyframe, *, every_stereo_match: bool = False) -> None:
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
        with np.errstate(divide="ignore", invalid="ignore"):
            far_depth = calib.fx * calib.baseline_m / (f.keypoints_px[:, 0] - f.right_x_px)
        far_ok = (
            free
            & ~np.isfinite(f.depth_m)
            & (far_depth > 0)
            & (far_depth <= self.config.max_point_depth_baselines * calib.baseline_m)
        )
        far = np.flatnonzero(far_ok)
        if not every_stereo_match:
            far = far[np.argsort(far_depth[far])][: max(self.config.min_new_points - len(close), 0)]
        cand = np.concatenate([close, far])
        if not every_stereo_match:
            depth_order = np.argsort(
                np.where(np.isfinite(f.depth_m[cand]), f.depth_m[cand], far_depth[cand])
            )
            cand = cand[depth_order[: self.config.max_new_points]]
        if len(cand) == 0:
            return
        z = np.where(np.isfinite(f.depth_m[cand]), f.depth_m[cand], far_depth[cand]).astype(
            np.float64
        )
        uv = f.keypoints_px[cand].astype(np.float64)
        xyz_cam = np.column_stack(
            [(uv[:, 0] - calib.cx) * z / calib.fx, (uv[:, 1] - calib.cy) * z / calib.fy, z]
        )
        ids = self._points.add(
            transform_points(kf.T_map_cam, xyz_cam), kf.features.descriptors[cand], kf.rank
        )
        kf.point_ids[cand] = ids
        for kp, pid in zip(cand.tolist(), ids.tolist(), strict=True):
            self._points.obs[pid][kf.rank] = kp
        self._update_points(ids)

    def _update_points(self, ids: NDArray[np.int64]) -> None:
        """Mean viewing direction, distance range (from the first observing keyframe) and
        representative descriptor (least median Hamming distance to the other observations)
        of the given points, vectorised over all their observations."""
        pts = self._points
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
            kf = self._keyframes[k]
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
        scale = self._scale_factor
        pts.max_dist[uniq] = dist[group_start] * scale ** octave[group_start]
        pts.min_dist[uniq] = pts.max_dist[uniq] / scale ** (self.config.n_levels - 1)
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

    def _fuse(self, kf_id: int, neighbours: list[int] | None = None) -> None:
        """ORB-SLAM2's SearchInNeighbors: the new keyframe's points are projected into its
        ``fuse_keyframes`` best covisible keyframes (or ``neighbours``: the other side of a
        loop) and theirs into it; a point that lands on a
        keypoint without a point gains that observation, one that lands on another point's
        keypoint is merged with it (the one with more observations stays). Tracking misses
        some points; without this their keypoints become duplicate points that split the
        observations bundle adjustment needs."""
        if neighbours is None:
            neighbours = [
                k for k, _ in self._covisible(kf_id).most_common(self.config.fuse_keyframes)
            ]
        touched: set[int] = set()
        ids = self._keyframes[kf_id].point_ids
        own = ids[ids >= 0]
        for k in neighbours:
            touched |= self._fuse_into(k, own)
            theirs = self._keyframes[k].point_ids
            touched |= self._fuse_into(kf_id, theirs[theirs >= 0])
            own = ids[ids >= 0]
        alive = [p for p in touched if not self._points.bad[p]]
        if alive:
            self._update_points(np.asarray(sorted(alive), dtype=np.int64))
        self.n_fused += len(touched)

    def _fuse_into(self, kf_id: int, pids: NDArray[np.int64]) -> set[int]:
        """Project ``pids`` into keyframe ``kf_id`` and fuse (see :meth:`_fuse`); the point
        ids that gained observations."""
        pts = self._points
        kf = self._keyframes[kf_id]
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
            scale_factor=self._scale_factor,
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
                kf.point_ids[kp] = pid
                pts.obs[pid][kf_id] = kp
                touched.add(pid)
            elif other != pid and not pts.bad[other]:
                keep, drop = (
                    (pid, other) if len(pts.obs[pid]) >= len(pts.obs[other]) else (other, pid)
                )
                self._replace_point(drop, keep)
                touched.add(keep)
        return touched

    def _replace_point(self, drop: int, keep: int) -> None:
        """Move ``drop``'s observations to ``keep`` (ORB-SLAM2's MapPoint::Replace)."""
        pts = self._points
        for k, kp in list(pts.obs[drop].items()):
            if k in pts.obs[keep]:
                self._keyframes[k].point_ids[kp] = -1
            else:
                self._keyframes[k].point_ids[kp] = keep
                pts.obs[keep][k] = kp
        pts.obs[drop] = {}
        pts.found[keep] += pts.found[drop]
        pts.visible[keep] += pts.visible[drop]
        pts.bad[drop] = True

    def _covisible(self, kf_id: int) -> Counter[int]:
        """Keyframes sharing points with ``kf_id`` and how many."""
        shared: Counter[int] = Counter()
        ids = self._keyframes[kf_id].point_ids
        for pid in ids[ids >= 0].tolist():
            if not self._points.bad[pid]:
                shared.update(self._points.obs[pid].keys())
        shared.pop(kf_id, None)
        return shared

    def _erase_observation(self, pid: int, kf_id: int) -> None:
        kp = self._points.obs[pid].pop(kf_id, None)
        if kp is not None:
            self._keyframes[kf_id].point_ids[kp] = -1

    def _erase_point(self, pid: int) -> None:
        for kf_id in list(self._points.obs[pid]):
            self._erase_observation(pid, kf_id)
        self._points.bad[pid] = True

    def _cull_points(self) -> None:
        pts = self._points
        current = len(self._keyframes) - 1
        since = current - pts.created_rank
        recent = np.flatnonzero(~pts.bad & (since <= 3))
        if len(recent) == 0:
            return
        n_kf = np.array([len(pts.obs[int(p)]) for p in recent], dtype=np.int64)
        cull = recent_points_to_cull(
            found=pts.found[recent],
            visible=pts.visible[recent],
            n_keyframes=n_kf,
            keyframes_since_creation=since[recent],
            min_found_ratio=self.config.cull_found_ratio,
            min_keyframes=self.config.cull_min_keyframes,
        )
        for pid in recent[cull].tolist():
            self._erase_point(pid)
        self.n_culled_points += int(np.count_nonzero(cull))

    def _local_bundle_adjustment(self, kf_id: int) -> None:
        c = self.config
        covisible = self._covisible(kf_id)
        window = [kf_id] + [k for k, _ in covisible.most_common(c.ba_window_keyframes - 1)]
        ids = np.concatenate([self._keyframes[k].point_ids for k in window])
        ids = np.unique(ids[ids >= 0])
        ids = ids[~self._points.bad[ids]]
        # Points seen by one keyframe only are fixed by their stereo depth alone: leaving them
        # out halves the problem and changes no pose.
        n_obs = np.array([len(self._points.obs[int(p)]) for p in ids], dtype=np.int64)
        ids = ids[n_obs >= 2]
        if len(ids) == 0:
            return
        outside: Counter[int] = Counter()
        for pid in ids.tolist():
            outside.update(k for k in self._points.obs[pid] if k not in window)
        fixed = [k for k, _ in outside.most_common(c.ba_fixed_keyframes)]
        previous = self._previous_keyframe_id(kf_id)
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
            self._points.xyz[ids],
            obs,
            calibration=self.calibration,
            scale_factor=self._scale_factor,
            fixed_cameras=fixed_mask,
            max_evaluations=c.ba_max_evaluations,
            factors=self._pose_factors(cams),
        )
        self.n_local_ba += 1
        self._apply_bundle(result, window, ids, obs, kf_arr)
        self._last_T = self._keyframes[kf_id].T_map_cam.copy()

    def _global_bundle_adjustment(self) -> None:
        """Every keyframe and every point seen twice, the first keyframe fixed
        (:func:`.full_bundle.full_bundle_adjust`, gtsam), after a loop correction (ORB-SLAM2's
        global BA)."""
        cams = [k for k, kf in enumerate(self._keyframes) if not kf.bad]
        ids = np.flatnonzero(~self._points.bad)
        n_obs = np.array([len(self._points.obs[int(p)]) for p in ids], dtype=np.int64)
        ids = ids[n_obs >= 2].astype(np.int64)
        if len(cams) < 2 or len(ids) == 0:
            return
        obs, kf_arr = self._observations(cams, ids)
        result = full_bundle_adjust(
            self._cameras(cams),
            self._points.xyz[ids],
            obs,
            calibration=self.calibration,
            scale_factor=self._scale_factor,
            factors=self._pose_factors(cams),
        )
        self.n_global_ba += 1
        self._apply_bundle(result, cams[1:], ids, obs, kf_arr, first=1)

    def _cameras(self, cams: list[int]) -> NDArray[np.float64]:
        """``T_cam_map`` (N, 4, 4) of the keyframes ``cams``."""
        return np.array([invert_pose(self._keyframes[k].T_map_cam) for k in cams])

    def _observations(
        self, cams: list[int], ids: NDArray[np.int64]
    ) -> tuple[Observations, NDArray[np.int64]]:
        """The observations of points ``ids`` by keyframes ``cams`` (camera and point indices
        into those lists) and each observation's keyframe id."""
        cam_index = {k: i for i, k in enumerate(cams)}
        pt_index = {pid: i for i, pid in enumerate(ids.tolist())}
        rows_cam, rows_pt, rows_kp = [], [], []
        for pid in ids.tolist():
            for k, kp in self._points.obs[pid].items():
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
            f = self._keyframes[k].features
            uv[sel] = f.keypoints_px[kp_arr[sel]]
            right[sel] = _close_right_x(f)[kp_arr[sel]]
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
            self._keyframes[k].T_map_cam = invert_pose(result.T_cam_map[i])
        self._points.xyz[ids] = result.points
        good = inlier_mask(
            result.T_cam_map, result.points, obs, self.calibration, self._scale_factor
        )
        for row in np.flatnonzero(~good).tolist():
            self._erase_observation(int(ids[obs.point[row]]), int(kf_arr[row]))
        for pid in ids.tolist():
            if not self._points.obs[pid]:
                self._points.bad[pid] = True
        self._update_points(ids)

    def _previous_keyframe_id(self, kf_id: int) -> int | None:
        """The keyframe before ``kf_id`` in driving order (culled ones skipped)."""
        earlier = [k for k in range(kf_id) if not self._keyframes[k].bad]
        return earlier[-1] if earlier else None

    def _pose_factors(self, cams: list[int]) -> PoseFactors | None:
        """Floor prior and odometry factors between consecutive keyframes among ``cams`` (see
        :class:`MapperConfig`); ``None`` when neither applies."""
        c = self.config
        chain = [k for k in sorted(cams) if self._keyframes[k].T_odom_base is not None]
        pairs = [(a, b) for a, b in itertools.pairwise(chain) if self._previous_keyframe_id(b) == a]
        if not c.floor and not pairs:
            return None
        index = {k: i for i, k in enumerate(cams)}
        motion = np.zeros((len(pairs), 3))
        for row, (a, b) in enumerate(pairs):
            Ta, Tb = self._keyframes[a].T_odom_base, self._keyframes[b].T_odom_base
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

    def _on_floor(self, T_map_cam: Matrix4) -> Matrix4:
        """``T_map_cam`` with its base_link moved onto the floor plane (x, y, yaw kept)."""
        R, p = base_poses(
            self.T_base_cam,
            invert_pose(T_map_cam)[None, :3, :3],
            invert_pose(T_map_cam)[None, :3, 3],
        )
        yaw = float(np.arctan2(R[0, 1, 0], R[0, 0, 0]))
        return yaw_pose(float(p[0, 0]), float(p[0, 1]), yaw, self._floor_z_m) @ self.T_base_cam

    # ------------------------------------------------------------------ loop closing

    def _planar_pose(self, T_map_cam: Matrix4) -> tuple[float, float, float]:
        """(x, y, yaw) of the base_link of a camera pose."""
        T = T_map_cam @ self.T_cam_base
        return float(T[0, 3]), float(T[1, 3]), float(np.arctan2(T[1, 0], T[0, 0]))

    def _close_loops(self) -> None:
        """Detect loops, correct the keyframe chain and the points (see :class:`MapperConfig`)."""
        lc = self.config.loop
        kfs = [k for k, kf in enumerate(self._keyframes) if not kf.bad]
        planar = np.array([self._planar_pose(self._keyframes[k].T_map_cam) for k in kfs])
        loops: list[LoopEdge] = []
        for i, k in enumerate(kfs):
            if i < lc.min_rank_gap:
                continue
            old = planar[: i - lc.min_rank_gap + 1]
            distance = np.hypot(old[:, 0] - planar[i, 0], old[:, 1] - planar[i, 1])
            turn = np.abs(wrap_angles(old[:, 2] - planar[i, 2]))
            near = np.flatnonzero((distance <= lc.max_distance_m) & (turn <= lc.max_angle_rad))
            if len(near) == 0:
                continue
            j = int(near[np.argmin(distance[near])])
            T_loop = self._place_against(
                k, [kfs[n] for n in range(i - lc.min_rank_gap + 1)], kfs[j]
            )
            if T_loop is None:
                continue
            loop_pose = np.array([self._planar_pose(T_loop)])
            if np.hypot(*(loop_pose[0, :2] - planar[i, :2])) > lc.max_distance_m:
                continue
            one, two = np.array([0]), np.array([1])
            dx, dy, dyaw = relative(np.vstack([planar[j], loop_pose]), one, two)[0].tolist()
            loops.append(LoopEdge(j, i, (dx, dy, dyaw)))
        self.n_loops = len(loops)
        if not loops:
            return
        corrected = optimize_pose_graph(planar, loops, lc)
        delta: dict[int, Matrix4] = {}
        for (x, y, yaw), k in zip(corrected.tolist(), kfs, strict=True):
            kf = self._keyframes[k]
            new = yaw_pose(x, y, yaw, self._floor_z_m) @ self.T_base_cam
            delta[k] = new @ invert_pose(kf.T_map_cam)
            kf.T_map_cam = new
        pts = self._points
        good = np.flatnonzero(~pts.bad)
        for pid in good.tolist():
            observers = [k for k in pts.obs[pid] if k in delta]
            if observers:
                D = delta[min(observers)]
                pts.xyz[pid] = D[:3, :3] @ pts.xyz[pid] + D[:3, 3]
        self._update_points(good)
        for edge in loops:
            before = kfs[edge.first]
            side = [k for k, _ in self._covisible(before).most_common(self.config.fuse_keyframes)]
            self._fuse(kfs[edge.second], [before, *side])
        self._global_bundle_adjustment()

    def _place_against(self, k: int, old: list[int], candidate: int) -> Matrix4 | None:
        """``T_map_cam`` of keyframe ``k`` solved against the points of ``candidate`` and its
        covisible keyframes among ``old`` (descriptor matching, PnP, refinement with a
        projection search), or ``None`` with fewer than ``loop.min_inliers`` inliers."""
        allowed = set(old)
        neighbours = [candidate] + [
            n
            for n, _ in self._covisible(candidate).most_common(self.config.local_map_keyframes)
            if n in allowed
        ]
        ids = np.concatenate([self._keyframes[n].point_ids for n in neighbours])
        ids = np.unique(ids[ids >= 0])
        ids = ids[~self._points.bad[ids]]
        features = self._keyframes[k].features
        if len(ids) < self.config.min_matches:
            return None
        m = match_descriptors(
            features.descriptors, self._points.desc[ids], max_hamming=HAMMING_LOW, ratio=0.7
        )
        if len(m) < self.config.min_matches:
            return None
        kp = m.rows.astype(np.int64)
        pt = ids[m.keypoints]
        pose = self._solve_pnp(features, kp, pt, self._keyframes[k].T_map_cam)
        if pose is None:
            return None
        refined = self._refine_with_local_map(features, ids, pose)
        if refined is None or len(refined[2]) < self.config.loop.min_inliers:
            return None
        return refined[0]

    def _cull_keyframes(self, kf_id: int) -> int:
        covisible = self._covisible(kf_id)
        candidates = sorted(k for k in covisible if k != 0 and not self._keyframes[k].bad)
        if not candidates:
            return 0
        keyframe_points: dict[int, list[tuple[int, int]]] = {}
        observers: dict[int, dict[int, int]] = {}
        for k in candidates:
            f = self._keyframes[k].features
            ids = self._keyframes[k].point_ids
            close = np.flatnonzero((ids >= 0) & np.isfinite(f.depth_m))
            keyframe_points[k] = [(int(ids[i]), int(f.octaves[i])) for i in close]
            for pid, _ in keyframe_points[k]:
                if pid not in observers:
                    observers[pid] = {
                        o: int(self._keyframes[o].features.octaves[kp])
                        for o, kp in self._points.obs[pid].items()
                    }
        redundant = redundant_keyframes(
            candidates,
            keyframe_points,
            observers,
            redundancy_ratio=self.config.redundancy_ratio,
            min_other_observers=self.config.redundancy_observers,
        )
        for k in redundant:
            kf = self._keyframes[k]
            for pid in kf.point_ids[kf.point_ids >= 0].tolist():
                self._erase_observation(pid, k)
                if not self._points.obs[pid]:
                    self._points.bad[pid] = True
            kf.bad = True
        self.n_culled_keyframes += len(redundant)
        if self._ref_kf in redundant:
            self._ref_kf = kf_id
        return len(redundant)

    # ------------------------------------------------------------------ export

    def _export(self) -> VisualMap:
        pts = self._points
        kfs = [kf for kf in self._keyframes if not kf.bad]
        used = np.zeros(len(pts), dtype=bool)
        for kf in kfs:
            ids = kf.point_ids[kf.point_ids >= 0]
            used[ids[~pts.bad[ids]]] = True
        new_id = np.full(len(pts), -1, dtype=np.int64)
        new_id[used] = np.arange(np.count_nonzero(used))
        # Every keypoint is kept; mapfile.save_map drops those without a point (compact).
        rows = [np.arange(len(kf.features)) for kf in kfs]
        offsets = np.concatenate([[0], np.cumsum([len(r) for r in rows])]).astype(np.int64)

        def gather(getter: Callable[[_Keyframe], NDArray[np.generic]]) -> list[NDArray[np.generic]]:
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
            reference_line=np.array([(T @ self.T_cam_base)[:3, 3] for T in kf_T]).reshape(-1, 3),
            calibration=self.calibration,
            T_base_cam=self.T_base_cam.copy(),
            scale_factor=self._scale_factor,
            condition=self.condition,
            T_align=np.eye(4),
        )


def _close_right_x(features: StereoFeatures) -> NDArray[np.float64]:
    """Right-image x of the keypoints whose stereo depth the front end trusts (NaN for the far
    ones): far stereo matches seed point depths but are optimised as monocular observations,
    since their disparity is too small to be unbiased (it inflated KITTI's scale by 5 %)."""
    return np.where(np.isfinite(features.depth_m), features.right_x_px, np.nan).astype(np.float64)


def odometry_pose_at(
    stamps_ns: NDArray[np.int64], poses: list[Pose2D], stamp_ns: int
) -> Matrix4 | None:
    """Planar odometry pose (4x4 ``T_odom_base``) interpolated at ``stamp_ns``; ``None`` outside
    the odometry's time span."""
    if len(stamps_ns) == 0 or stamp_ns < stamps_ns[0] or stamp_ns > stamps_ns[-1]:
        return None
    i = int(np.searchsorted(stamps_ns, stamp_ns))
    if stamps_ns[i] == stamp_ns:
        p = poses[i]
    else:
        t0, t1 = int(stamps_ns[i - 1]), int(stamps_ns[i])
        p = poses[i - 1].interpolate(poses[i], (stamp_ns - t0) / (t1 - t0))
    return yaw_pose(p.x, p.y, p.yaw)


def build_map(
    features: Iterable[StereoFeatures],
    *,
    calibration: StereoCalibration,
    T_base_cam: NDArray[np.float64],
    condition: str,
    start_pose: Pose2D | None = None,
    odometry: Trajectory | None = None,
    config: MapperConfig | None = None,
    on_frame: Callable[[TrackResult], None] | None = None,
) -> VisualMap:
    """Build a map from a stream of stereo features (see the module docstring).

    ``odometry``: wheel odometry (odom → base_link, planar) stamped in the frames' clock; frames
    outside its span fall back to the constant-velocity model. ``on_frame`` is called with every
    frame's :class:`TrackResult` (progress, logs).
    """
    mapper = Mapper(
        calibration=calibration,
        T_base_cam=T_base_cam,
        condition=condition,
        start_pose=start_pose,
        config=config,
    )
    odom_stamps = odometry.stamps_ns if odometry is not None else np.zeros(0, np.int64)
    odom_poses = odometry.poses2d() if odometry is not None else []
    for f in features:
        result = mapper.add(f, odometry_pose_at(odom_stamps, odom_poses, f.stamp_ns))
        if on_frame is not None:
            on_frame(result)
    return mapper.finish()
