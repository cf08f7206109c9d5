"""Stereo mapping: build a :class:`VisualMap` from a stream of :class:`StereoFeatures`.

ORB-SLAM2's tracking, local mapping and (when the map is finished) loop closing, one module
each behind the :class:`Mapper` facade:

- :mod:`.map_store`: keyframes, map points, observations, the covisibility graph, the export.
- :mod:`.tracking`: each frame's pose (motion model, local-map search, PnP, motion-only
  refinement, the wide-baseline fallback, the odometry bridge) and the keyframe decision.
- :mod:`.local_mapping`: a new keyframe's points, recent-point culling, fusion, local bundle
  adjustment, keyframe culling; the global bundle adjustment.
- :mod:`.loop_closer` (with ``loop_closing``): loop candidates, their verification, the pose
  graph correction (:mod:`.loop_closing`), fusion of the loop's sides, a global bundle
  adjustment.

The first frame with enough stereo depth becomes the first keyframe; its map points come from
stereo depth. Its base_link pose is the map origin, or ``start_pose`` when given.

Frames (see :mod:`.model`): poses ``T_map_cam`` map the camera optical frame into the map;
``T_map_base = T_map_cam @ inv(T_base_cam)``. Units: metres, radians, pixels.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from robotstack.errors import ConfigError, InputError
from robotstack.geometry import Pose2D
from robotstack.localizers.visual.geometry3d import Matrix4, check_pose, invert_pose, yaw_pose
from robotstack.localizers.visual.local_mapping import LocalMapper
from robotstack.localizers.visual.loop_closer import LoopCloser
from robotstack.localizers.visual.loop_closing import LoopConfig
from robotstack.localizers.visual.map_store import MapStore
from robotstack.localizers.visual.model import StereoFeatures, VisualMap
from robotstack.localizers.visual.tracking import Tracker
from robotstack.ranges import COUNT, NON_NEGATIVE, POSITIVE, Range, check_fields
from robotstack.stereo import StereoCalibration
from robotstack.tum import Trajectory


class TrackingLostError(InputError):
    """The mapper could not place a frame in the map (the map would be wrong past it)."""


#: The range of each numeric field.
_RANGES = {
    "n_levels": Range(1, 16, integer=True),
    "min_init_points": Range(10, integer=True),
    "min_new_points": Range(0, integer=True),
    "max_new_points": COUNT,
    "max_point_depth_baselines": POSITIVE,
    "motion_radius_px": POSITIVE,
    "local_radius_px": POSITIVE,
    "local_octave_range": Range(-2, 2, integer=True),
    "min_matches": Range(6, integer=True),
    "min_pnp_inliers": Range(6, integer=True),
    "min_inliers": Range(6, integer=True),
    "motion_min_inlier_ratio": Range(0.0, 1.0),
    "pnp_reprojection_px": POSITIVE,
    "pnp_iterations": Range(10, integer=True),
    "reference_ratios": Range(0.0, 1.0, low_open=True),
    "reference_radii_px": POSITIVE,
    "reference_pnp_iterations": Range(10, integer=True),
    "local_map_keyframes": COUNT,
    "keyframe_tracked_ratio": Range(0.0, 1.0, low_open=True),
    "keyframe_min_tracked": Range(0, integer=True),
    "min_keyframe_distance_m": NON_NEGATIVE,
    "min_keyframe_angle_rad": NON_NEGATIVE,
    "max_frames_between_keyframes": COUNT,
    "min_frames_between_keyframes": Range(0, integer=True),
    "close_depth_baselines": POSITIVE,
    "ba_window_keyframes": COUNT,
    "ba_fixed_keyframes": COUNT,
    "ba_max_evaluations": COUNT,
    "triangulation_keyframes": Range(0, integer=True),
    "triangulation_ratio": Range(0.0, 1.0, low_open=True),
    "fuse_keyframes": Range(0, integer=True),
    "fuse_radius_px": POSITIVE,
    "fuse_ratio": Range(0.0, 1.0, low_open=True),
    "cull_found_ratio": Range(0.0, 1.0),
    "cull_min_keyframes": COUNT,
    "redundancy_ratio": Range(0.0, 1.0, low_open=True),
    "redundancy_observers": COUNT,
    "floor_sigma_m": POSITIVE,
    "tilt_sigma_rad": POSITIVE,
    "odom_sigma_m": POSITIVE,
    "odom_sigma_rad": POSITIVE,
    "odom_sigma_fraction": NON_NEGATIVE,
}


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
      map search to accept a pose (ORB-SLAM2: 30); ``motion_min_inlier_ratio``: a motion-model
      pose keeping fewer than this fraction of the last frame's inliers is checked against the
      wide-baseline fallback (our addition: a missed turn looks like a sideways shift for far
      points, and keeps about half; never in localization mode, where a failed motion model
      goes to relocalization as in ORB-SLAM2); ``motion_pnp_ransac``: the motion model's pose
      comes from PnP RANSAC on its guided matches before motion-only BA (our addition, kept
      for the mapper: without it, as ORB-SLAM2 and the localizer, the KITTI excerpt's every
      2nd frame built at 0.660 m keyframe ATE instead of 0.648 m, every 3rd at 0.842 instead
      of 0.860 m; see docs/visual-mapping.md).
    - ``local_octave_range``: keypoint levels of the local-map search around each point's
      predicted one (ORB-SLAM2: one below to at it, the localizer's; the mapper keeps ±1).
    - ``pnp_reprojection_px`` / ``pnp_iterations``: RANSAC gate (px) and iterations.
    - ``reference_ratios``, ``reference_radii_px``, ``reference_pnp_iterations``: the
      wide-baseline fallback (see :meth:`.tracking.Tracker._track_reference`): ratio tests of its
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
    - ``triangulation_keyframes``: new points are also triangulated between a new keyframe
      and this many of its best covisible keyframes
      (:meth:`.local_mapping.LocalMapper.triangulate`; ORB-SLAM2: 10; off, 0, by default:
      with 5 or 10, KITTI's keyframe ATE is about that without it on all frames and every 2nd,
      better on every 3rd, at about twice the CPU per frame, and one of the demo's four slam
      maps got worse, see docs/visual-mapping.md);
      ``triangulation_ratio``: ratio test of that epipolar matching.
    - ``fuse_keyframes``/``fuse_radius_px``/``fuse_ratio``: point fusion with the best
      covisible keyframes (:meth:`.local_mapping.LocalMapper.fuse`; 0 turns it off), its
      search radius (px at octave 0) and ratio test (1: none, as ORB-SLAM2's Fuse).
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
      keyframe chain by a planar pose graph (:mod:`.loop_closing`), every point moves with its
      reference keyframe (the oldest that observes it), the loop's two sides are fused and a
      global bundle adjustment follows (:mod:`.loop_closer`).
    """

    n_levels: int = 8
    min_init_points: int = 50
    min_new_points: int = 300
    max_new_points: int = 250
    max_point_depth_baselines: float = 100.0
    motion_radius_px: float = 7.0
    local_radius_px: float = 3.0
    local_octave_range: tuple[int, int] = (-1, 1)
    min_matches: int = 20
    min_pnp_inliers: int = 10
    min_inliers: int = 30
    motion_min_inlier_ratio: float = 0.5
    motion_pnp_ransac: bool = True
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
    triangulation_keyframes: int = 0
    triangulation_ratio: float = 0.8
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
        check_fields(self, _RANGES)
        if not self.reference_radii_px:
            raise ConfigError("must not be empty", field="reference_radii_px")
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


class Mapper:
    """Streaming stereo mapper: feed frames with :meth:`add`, get the map with :meth:`finish`.

    ``calibration``: rectified intrinsics of every frame; ``T_base_cam``: camera mount (4x4,
    camera optical → base_link); ``condition``: label stored in the map; ``start_pose``: planar
    base_link pose of the first keyframe in the map frame (default: the map frame is the first
    keyframe's base_link). ``store`` is the map being built (:class:`.map_store.MapStore`).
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
        floor_z_m = float(T_map_base0[2, 3])
        self.store = MapStore(n_levels=self.config.n_levels)
        self._tracker = Tracker(
            self.store,
            self.config,
            calibration=calibration,
            T_base_cam=self.T_base_cam,
            floor_z_m=floor_z_m,
        )
        self._local_mapper = LocalMapper(
            self.store,
            self.config,
            calibration=calibration,
            T_base_cam=self.T_base_cam,
            floor_z_m=floor_z_m,
        )
        self._loop_closer = LoopCloser(
            self.store,
            self.config,
            tracker=self._tracker,
            local_mapper=self._local_mapper,
            T_base_cam=self.T_base_cam,
            floor_z_m=floor_z_m,
        )
        self.frames_skipped_before_init = 0

    # ------------------------------------------------------------------ public

    @property
    def n_keyframes(self) -> int:
        """Keyframes currently in the map (culled ones excluded)."""
        return self.store.n_keyframes

    @property
    def n_points(self) -> int:
        """Map points currently in the map (bad ones excluded)."""
        return self.store.n_points

    @property
    def n_local_ba(self) -> int:
        """Local bundle adjustments run."""
        return self._local_mapper.n_local_ba

    @property
    def n_culled_points(self) -> int:
        """Recent map points culled."""
        return self._local_mapper.n_culled_points

    @property
    def n_culled_keyframes(self) -> int:
        """Redundant keyframes culled."""
        return self._local_mapper.n_culled_keyframes

    @property
    def n_fused(self) -> int:
        """Points that gained observations by fusion (local mapping and loop closing)."""
        return self._local_mapper.n_fused

    @property
    def n_triangulated(self) -> int:
        """Points triangulated between two keyframes' matches (before any culling)."""
        return self._local_mapper.n_triangulated

    @property
    def n_global_ba(self) -> int:
        """Global bundle adjustments run (one after a loop correction)."""
        return self._local_mapper.n_global_ba

    @property
    def n_loops(self) -> int:
        """Loop edges found by :meth:`finish` (with ``loop_closing``)."""
        return self._loop_closer.n_loops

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
        self.store.scale_factor = features.scale_factor
        if not self.store.keyframes:
            return self._initialize(features, T_odom_base)
        tracked = self._tracker.track(features, T_odom_base)
        if tracked is None:
            raise TrackingLostError(
                f"tracking lost: fewer than {self.config.min_inliers} inlier map points against "
                f"the local map and against the last keyframe (stamp {features.stamp_ns} ns)",
                source=f"frame {features.sequence}",
            )
        T_map_cam, matched_kp, matched_pt = tracked.T_map_cam, tracked.keypoints, tracked.points
        method = tracked.method
        culled: list[int] = []
        inserted = method == "odometry" or self._tracker.need_keyframe(
            features, T_map_cam, matched_kp, matched_pt
        )
        if inserted:
            kf, culled = self._local_mapper.insert_keyframe(
                features, T_map_cam, matched_kp, matched_pt, T_odom_base
            )
            T_map_cam = self._tracker.keyframe_inserted(kf, culled)
        return TrackResult(
            features.stamp_ns,
            features.sequence,
            T_map_cam,
            len(matched_pt),
            method,
            inserted,
            len(culled),
        )

    def finish(self) -> VisualMap:
        """The map built so far (keyframes in driving order, points renumbered)."""
        if not self.store.keyframes:
            raise InputError("no frame had enough stereo depth to start a map", source="mapper")
        if self.config.loop_closing:
            self._loop_closer.close_loops()
        return self.store.export(
            calibration=self.calibration, T_base_cam=self.T_base_cam, condition=self.condition
        )

    def _initialize(self, features: StereoFeatures, T_odom_base: Matrix4 | None) -> TrackResult:
        """The first frame with ``min_init_points`` stereo points becomes the first keyframe,
        with a point for every stereo match; frames before are skipped."""
        n_depth = int(np.count_nonzero(np.isfinite(features.depth_m)))
        if n_depth < self.config.min_init_points:
            self.frames_skipped_before_init += 1
            return TrackResult(
                features.stamp_ns, features.sequence, self._T_map_cam0, 0, "init", False
            )
        kf = self.store.add_keyframe(features, self._T_map_cam0, T_odom_base)
        self._local_mapper.create_points(kf, every_stereo_match=True)
        self._tracker.start(kf, T_odom_base)
        return TrackResult(
            features.stamp_ns, features.sequence, self._T_map_cam0, n_depth, "init", True
        )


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
    for f, T_odom_base in with_odometry(features, odometry):
        result = mapper.add(f, T_odom_base)
        if on_frame is not None:
            on_frame(result)
    return mapper.finish()


def with_odometry(
    features: Iterable[StereoFeatures], odometry: Trajectory | None
) -> Iterator[tuple[StereoFeatures, Matrix4 | None]]:
    """Each frame with the wheel odometry pose at its stamp (:func:`odometry_pose_at`; ``None``
    outside the odometry's span or without odometry)."""
    odom_stamps = odometry.stamps_ns if odometry is not None else np.zeros(0, np.int64)
    odom_poses = odometry.poses2d() if odometry is not None else []
    for f in features:
        yield f, odometry_pose_at(odom_stamps, odom_poses, f.stamp_ns)
