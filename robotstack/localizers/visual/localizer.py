"""Localization mode in a visual sparse map: tracking only, the map is never changed.

Per frame, the mapper's tracker in localization mode (:class:`.tracking.Tracker` on a
:class:`.map_view.LoadedMapView`, ORB-SLAM2's ``InformOnlyTracking``): the constant-velocity
motion model scaled by the frame interval, the projection search of the local map around the
prediction with motion-only optimisation from it (no RANSAC, :mod:`.pose_solver`), the
local-map search and refinement, and relocalization from the place index's candidate keyframes
(:mod:`.place`) when that fails (no wide-baseline fallback, as ORB-SLAM2 in localization mode).
This module adds what a localizer answers for:

1. a pose is accepted when the tracker places the frame with ``min_inliers`` inliers, their
   RMS reprojection error is small, the pose stays within ``max_jump_m``/``max_jump_rad`` of
   the motion model's prediction and its position standard deviation (from the refinement's
   information matrix) is below ``max_position_sigma_m``; otherwise the frame relocalizes;
2. a relocalization is accepted only with ``reloc_min_inliers`` inliers (and a share of a
   typical keyframe's points) and a stricter position sigma; of those, the candidate with most
   inliers (of as many, the smallest position sigma) is taken when no other one contradicts
   it (an ambiguous place is LOST, not a guess); while lost it is tried at most
   every ``reloc_interval_s`` of frame time;
3. frames of another calibration than the map's are LOST.

Output: map→base_link :class:`PoseEstimate` (``T_map_base = T_map_cam @ inv(T_base_cam)``, the
map's camera mount), planar (x, y, yaw of base_link), ``quality`` = inlier count. The full 3D pose
of the last OK frame is :attr:`VisualLocalizer.T_map_base`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from robotstack.errors import ConfigError
from robotstack.estimate import PoseEstimate, Status
from robotstack.geometry import Pose2D
from robotstack.localizers.visual.geometry3d import invert_pose, rotation_angle, yaw_pose
from robotstack.localizers.visual.map_view import LoadedMapView
from robotstack.localizers.visual.mapping import MapperConfig
from robotstack.localizers.visual.model import StereoFeatures, VisualMap
from robotstack.localizers.visual.place import PlaceIndex
from robotstack.localizers.visual.tracking import Placement, Tracker
from robotstack.ranges import Range, check_value

#: Name of the derived input this localizer consumes.
STEREO_FEATURES = "stereo_features"


@dataclass(frozen=True)
class LocalizerConfig:
    """Tuning of the visual localizer (pixels are full-resolution, scaled by the octave).

    - ``min_inliers``: inliers needed to report OK while tracking.
    - ``reloc_min_inliers``: inliers needed to accept a relocalization (stricter), and at least
      ``reloc_support_fraction`` of the points a keyframe of this map typically observes (the
      median): a dense map needs more support than a sparse one.
    - ``max_rms``: RMS reprojection error of the inliers per residual component (u, v and, for
      stereo keypoints, u_right), in units of their octave's pixel size
      (``scale_factor ** octave`` px), above which the pose is refused.
    - ``wide_radius_px``/``narrow_radius_px``: search windows (px at octave 0) of the
      tracker's motion-model and local-map projection searches (its ``motion_radius_px`` and
      ``local_radius_px``).
    - ``ransac_px``: PnP RANSAC inlier threshold; ``reloc_pnp_iterations``: RANSAC iterations
      of relocalization (tracking uses no RANSAC).
    - ``max_jump_m``/``max_jump_rad``: largest disagreement between a tracked pose and the
      motion-model prediction.
    - ``local_keyframes``: keyframes (by shared matches) whose points form the local map.
    - ``reloc_candidates``: keyframes tried when relocalizing.
    - ``reloc_interval_s``: while lost, a relocalization is tried at most once per this much
      frame time (the first lost frame always tries). A relocalization costs 55-70 ms of CPU
      against a dense 50 m map, so a lost map tried on every frame would dominate the frame
      budget of all maps; a map that comes back waits at most this long (its selector window
      restarts anyway). Frames in between are LOST with the reason stated.
    - ``n_levels``: ORB pyramid levels of the map's features.
    - ``pixel_sigma_px``: keypoint position noise at octave 0 assumed for the covariance.
    - ``max_position_sigma_m``: a pose whose position standard deviation (largest axis of the
      planar covariance) exceeds this is refused: few or badly spread inliers.
      ``reloc_max_position_sigma_m``: the same, stricter, for a relocalization (no motion model
      backs it up). Measured: right relocalizations 0.003-0.02 m (sim office, KITTI), up to
      0.04 m (KITTI shrunk to VGA, far scene); wrong ones in a mismatched sim condition
      0.02-0.06 m: the check removes the weakest, not all.
    """

    min_inliers: int = 30
    reloc_min_inliers: int = 50
    reloc_support_fraction: float = 0.2
    max_rms: float = 1.5
    wide_radius_px: float = 10.0
    narrow_radius_px: float = 4.0
    ransac_px: float = 4.0
    reloc_pnp_iterations: int = 200
    max_jump_m: float = 1.0
    max_jump_rad: float = 0.35
    local_keyframes: int = 8
    reloc_candidates: int = 5
    reloc_interval_s: float = 0.3
    n_levels: int = 8
    pixel_sigma_px: float = 1.0
    max_position_sigma_m: float = 0.1
    reloc_max_position_sigma_m: float = 0.05

    @staticmethod
    def from_options(options: Mapping[str, Any], *, source: str) -> LocalizerConfig:
        """Build from a ``[[localizer]]`` table (unknown keys are refused)."""
        known = {f.name: f.type for f in fields(LocalizerConfig)}
        values: dict[str, Any] = {}
        for key, value in options.items():
            if key not in known:
                raise ConfigError(
                    f"unknown option (known: map, {', '.join(sorted(known))})",
                    source=source,
                    field=key,
                )
            allowed = Range(0, low_open=True, integer=known[key] in ("int", int))
            check_value(value, allowed, key, source=source)
            values[key] = value
        return LocalizerConfig(**values)

    def tracking(self) -> MapperConfig:
        """The settings of the tracker in localization mode: ORB-SLAM2's motion model without
        PnP RANSAC and its local-map search one level below the predicted one or at it (the
        mapper's defaults for the rest: PnP thresholds of relocalization)."""
        return MapperConfig(
            n_levels=self.n_levels,
            motion_radius_px=self.wide_radius_px,
            local_radius_px=self.narrow_radius_px,
            local_octave_range=(-1, 0),
            motion_pnp_ransac=False,
            min_inliers=self.min_inliers,
            pnp_reprojection_px=self.ransac_px,
            reference_pnp_iterations=self.reloc_pnp_iterations,
            local_map_keyframes=self.local_keyframes,
        )


@dataclass(frozen=True)
class _Solution:
    """A placement the localizer's checks passed: its ``T_cam_map``, inlier count and RMS
    error (octave-scaled px per residual component)."""

    placement: Placement
    T_cam_map: NDArray[np.float64]
    inliers: int
    rms: float
    information: NDArray[np.float64]


class VisualLocalizer:
    """Localization-only tracking in one :class:`VisualMap` (one instance per map).

    ``name`` is the instance name, ``frame`` the map id of the estimates. ``camera_mount``
    (``T_base_cam`` of the robot running it) defaults to the mount stored in the map.
    ``stage_timer``, when given (e.g. ``time.perf_counter_ns`` in a benchmark), times the stages
    into :attr:`stage_ns`; the localizer itself reads no clock.
    """

    def __init__(
        self,
        visual_map: VisualMap,
        *,
        name: str,
        frame: str | None = None,
        config: LocalizerConfig | None = None,
        camera_mount: NDArray[np.float64] | None = None,
        stage_timer: Callable[[], int] | None = None,
    ) -> None:
        self.map = visual_map
        self.config = config or LocalizerConfig()
        self._name = name
        self._frame = frame or name
        self._timer = stage_timer
        self._stage_ns: dict[str, int] = {}
        self._view = LoadedMapView(visual_map)
        self._reloc_min_inliers = max(
            self.config.reloc_min_inliers,
            math.ceil(self.config.reloc_support_fraction * self._view.typical_keyframe_points()),
        )
        self._place = PlaceIndex(visual_map, point_keyframes=self._view.point_keyframes)
        self._T_base_cam = visual_map.T_base_cam if camera_mount is None else camera_mount
        self._T_cam_base = invert_pose(self._T_base_cam)
        #: Asked (with the frame stamp) before each relocalization the interval allows; False
        #: defers it to a later frame (this one is LOST, the reason stated). A runtime sets it
        #: to share a per-frame budget among maps; ``None``: always allowed.
        self.reloc_permit: Callable[[int], bool] | None = None
        self._tracker = Tracker(
            self._view,
            self.config.tracking(),
            calibration=visual_map.calibration,
            T_base_cam=self._T_base_cam,
            stage_timer=stage_timer,
        )
        self.reset()

    @property
    def name(self) -> str:
        """Instance name."""
        return self._name

    @property
    def frame(self) -> str:
        """The map id: parent frame of the estimates."""
        return self._frame

    @property
    def T_map_base(self) -> NDArray[np.float64] | None:
        """4x4 map→base_link pose of the last OK frame (``None`` while lost)."""
        return self._T_map_base

    @property
    def stage_ns(self) -> dict[str, int]:
        """CPU time per stage since the last reset (ns, with ``stage_timer``): the tracker's
        ``projection_match`` and ``pnp`` (PnP RANSAC and refinement), and ``relocalization``
        (which includes its own projection searches and PnP)."""
        return {**self._tracker.stage_ns, **self._stage_ns}

    def reset(self, initial_pose: Pose2D | None = None) -> None:
        """Forget the tracking state; ``initial_pose`` (map frame, base_link) seeds the search."""
        self._tracker.lose()
        self._T_map_base: NDArray[np.float64] | None = None
        self._last_reloc_ns: int | None = None
        self._stage_ns = {}
        self._tracker.stage_ns = {}
        if initial_pose is not None and self.map.n_keyframes:
            line = self.map.reference_line
            nearest = int(
                np.argmin(np.hypot(line[:, 0] - initial_pose.x, line[:, 1] - initial_pose.y))
            )
            T_map_base = yaw_pose(
                initial_pose.x, initial_pose.y, initial_pose.yaw, float(line[nearest, 2])
            )
            self._tracker.start_at(T_map_base @ self._T_base_cam, nearest)

    def update(self, stamp_ns: int, inputs: Mapping[str, object]) -> PoseEstimate:
        """Localize one frame's features (``inputs["stereo_features"]``)."""
        features = inputs.get(STEREO_FEATURES)
        if not isinstance(features, StereoFeatures):
            return PoseEstimate.lost(stamp_ns, self._name, self._frame, "no stereo features")
        mismatch = self._calibration_mismatch(features)
        if mismatch:
            return PoseEstimate.lost(stamp_ns, self._name, self._frame, mismatch)
        solution: _Solution | None = None
        error = "no map points matched"
        tracking = self._tracker.has_pose
        if tracking:
            placed = self._tracker.place(features, stamp_ns)
            solution = None if placed is None else self._solution(placed)
            if solution is None:
                error = "tracking failed"
            elif not self._close(solution.T_cam_map, _prediction(placed)):
                solution, error = None, "pose jumped away from the motion model"
        if solution is None:
            # tracking just failed: relocalize at once; lost before: at the interval
            wait_ns = 0 if tracking else self._reloc_wait_ns(stamp_ns)
            if wait_ns > 0:
                self._lose()
                return PoseEstimate.lost(
                    stamp_ns,
                    self._name,
                    self._frame,
                    f"{error}; next relocalization in {wait_ns / 1e9:.2f} s",
                )
            if self.reloc_permit is not None and not self.reloc_permit(stamp_ns):
                self._lose()
                return PoseEstimate.lost(
                    stamp_ns, self._name, self._frame, f"{error}; relocalization deferred"
                )
            self._last_reloc_ns = stamp_ns
            start = self._tick()
            solution, reloc_error = self._relocalize(features)
            self._tock("relocalization", start)
            if solution is None:
                error = f"{error}; relocalization: {reloc_error}"
                self._lose()
                return PoseEstimate.lost(stamp_ns, self._name, self._frame, error)
        covariance = self._planar_covariance(solution)
        sigma_m = _position_sigma(covariance)
        if sigma_m > self.config.max_position_sigma_m:
            self._lose()
            return PoseEstimate.lost(
                stamp_ns,
                self._name,
                self._frame,
                f"pose too uncertain: position sigma {sigma_m:.3f} m with "
                f"{solution.inliers} inliers",
            )
        self._tracker.accept(solution.placement, stamp_ns)
        T_map_base = invert_pose(solution.T_cam_map) @ self._T_cam_base
        self._T_map_base = T_map_base
        yaw = math.atan2(T_map_base[1, 0], T_map_base[0, 0])
        return PoseEstimate(
            stamp_ns,
            self._name,
            self._frame,
            Status.OK,
            pose=Pose2D(float(T_map_base[0, 3]), float(T_map_base[1, 3]), yaw),
            covariance=covariance,
            quality=float(solution.inliers),
        )

    def _tick(self) -> int:
        return self._timer() if self._timer is not None else 0

    def _tock(self, stage: str, start: int) -> None:
        if self._timer is not None:
            self._stage_ns[stage] = self._stage_ns.get(stage, 0) + self._timer() - start

    def _reloc_wait_ns(self, stamp_ns: int) -> int:
        """Frame time (ns) until the next relocalization may be tried; 0 or less: now."""
        if self._last_reloc_ns is None or stamp_ns < self._last_reloc_ns:
            return 0  # first try, or the stream went back in time (a replay restarted)
        interval_ns = round(self.config.reloc_interval_s * 1e9)
        return self._last_reloc_ns + interval_ns - stamp_ns

    def _planar_covariance(self, solution: _Solution) -> NDArray[np.float64]:
        """3x3 covariance of base_link (x, y, yaw) in the map, from the fit's information
        matrix for a keypoint noise of ``pixel_sigma_px`` × octave scale.

        The increment ``(omega, v)`` acts on ``T_cam_map`` from the left, so base_link moves by
        ``R_map_cam ([t_cam_base]x omega - v)`` and turns by ``-R_map_cam omega``.
        """
        try:
            cov6 = np.linalg.inv(solution.information) * self.config.pixel_sigma_px**2
        except np.linalg.LinAlgError:
            return np.full((3, 3), 1e6)
        R_mc = solution.T_cam_map[:3, :3].T
        t = self._T_cam_base[:3, 3]
        lever = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
        J = np.zeros((3, 6))
        J[:2] = (R_mc @ np.hstack([lever, -np.eye(3)]))[:2]
        J[2, :3] = -R_mc[2]
        cov: NDArray[np.float64] = J @ cov6 @ J.T
        return (cov + cov.T) / 2.0

    def _calibration_mismatch(self, features: StereoFeatures) -> str | None:
        a, b = features.calibration, self.map.calibration
        if (a.width, a.height) != (b.width, b.height) or not math.isclose(a.fx, b.fx, rel_tol=0.01):
            return (
                f"frame calibration ({a.width}x{a.height}, fx {a.fx:.1f}) differs from the "
                f"map's ({b.width}x{b.height}, fx {b.fx:.1f})"
            )
        return None

    def _close(self, a: NDArray[np.float64], b: NDArray[np.float64]) -> bool:
        """Whether the ``T_cam_map`` poses ``a`` and ``b`` are within the jump limits."""
        delta = a @ invert_pose(b)
        moved = float(np.linalg.norm(invert_pose(a)[:3, 3] - invert_pose(b)[:3, 3]))
        return moved <= self.config.max_jump_m and (
            rotation_angle(delta[:3, :3]) <= self.config.max_jump_rad
        )

    def _lose(self) -> None:
        self._tracker.lose()
        self._T_map_base = None

    def _solution(self, placed: Placement) -> _Solution | None:
        """The placement as a solution, if its inliers have a small RMS error."""
        fit = placed.fit
        if fit is None:
            return None
        inl = fit.inliers
        rms = float(np.sqrt(np.sum(fit.chi2[inl]) / np.sum(fit.components[inl])))
        if rms > self.config.max_rms:
            return None
        T_cam_map = invert_pose(placed.T_map_cam)
        return _Solution(placed, T_cam_map, len(placed.points), rms, fit.information)

    def _relocalize(self, features: StereoFeatures) -> tuple[_Solution | None, str]:
        candidates = self._place.candidates(
            features.descriptors,
            max_candidates=self.config.reloc_candidates,
            neighbours=self._view.neighbours,
        )
        if not candidates:
            return None, "no keyframe recognised"
        ranked: list[tuple[int, float, _Solution]] = []
        for placed in self._tracker.relocalize(
            features, candidates, wanted_inliers=self._reloc_min_inliers
        ):
            solution = self._solution(placed)
            if solution is None or solution.inliers < self._reloc_min_inliers:
                continue
            sigma_m = _position_sigma(self._planar_covariance(solution))
            if sigma_m <= self.config.reloc_max_position_sigma_m:
                ranked.append((-solution.inliers, sigma_m, solution))
        if not ranked:
            return None, (
                f"no candidate reached {self._reloc_min_inliers} inliers with a position sigma "
                f"of at most {self.config.reloc_max_position_sigma_m} m"
            )
        # most inliers first; of as many, the better constrained (KITTI at VGA, third odd
        # frame: two candidates of 103 inliers, sigma 0.038 m at 0.02 m error, 0.041 m at 0.09)
        ranked.sort(key=lambda r: r[:2])
        solutions = [r[2] for r in ranked]
        best = solutions[0]
        for other in solutions[1:]:
            if other.inliers >= 0.8 * best.inliers and not self._close(
                other.T_cam_map, best.T_cam_map
            ):
                return None, "ambiguous place: candidates disagree"
        return best, ""


def _prediction(placed: Placement | None) -> NDArray[np.float64]:
    """The ``T_cam_map`` a tracked placement was predicted at."""
    assert placed is not None and placed.prediction is not None
    return invert_pose(placed.prediction)


def _position_sigma(covariance: NDArray[np.float64]) -> float:
    """Standard deviation (m) along the most uncertain horizontal axis of a planar covariance."""
    return math.sqrt(max(float(np.max(np.linalg.eigvalsh(covariance[:2, :2]))), 0.0))
