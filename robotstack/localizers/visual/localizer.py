"""Localization mode in a visual sparse map: tracking only, the map is never changed.

Per frame (ORB-SLAM2's localization mode):

1. predict the camera pose with a constant-velocity motion model (scaled by the frame interval);
2. project the points of the local map (keyframes that saw the last frame's matches and their
   covisible neighbours) that pass the visibility tests, match them on the keypoint grid in a wide
   window and refine the predicted pose on them (robust motion-only Gauss-Newton with stereo
   residuals, :mod:`.pose_solver`); too few inliers and the frame goes to relocalization;
3. project the local map again with that pose in a narrow window (keypoints one level below
   the predicted one or at it, as ORB-SLAM2's local-map search) for more matches, and refine
   again (χ² gate on the reprojection error scaled by the keypoint's octave);
4. accept the pose when the inliers reach ``min_inliers``, their RMS reprojection error is small
   and the pose stays within ``max_jump_m``/``max_jump_rad`` of the prediction; otherwise
   relocalize: retrieve keyframes from the place index, PnP RANSAC on each candidate's matches,
   the same refinement, and accept only a solution with ``reloc_min_inliers`` inliers that no
   other candidate contradicts (an ambiguous place is LOST, not a guess).

Output: map→base_link :class:`PoseEstimate` (``T_map_base = T_map_cam @ inv(T_base_cam)``, the
map's camera mount), planar (x, y, yaw of base_link), ``quality`` = inlier count. The full 3D pose
of the last OK frame is :attr:`VisualLocalizer.T_map_base`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from robotstack.errors import ConfigError
from robotstack.estimate import PoseEstimate, Status
from robotstack.geometry import Pose2D
from robotstack.localizers.visual.geometry3d import (
    invert_pose,
    matrix_to_rotvec,
    rotation_angle,
    rotvec_to_matrix,
    yaw_pose,
)
from robotstack.localizers.visual.matching import search_by_projection
from robotstack.localizers.visual.model import StereoFeatures, VisualMap, close_right_x
from robotstack.localizers.visual.place import PlaceIndex, point_keyframe_matrix
from robotstack.localizers.visual.pose_solver import PoseFit, refine_pose
from robotstack.localizers.visual.runs import expand_runs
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
    - ``wide_radius_px``/``narrow_radius_px``: search windows of the two projection passes.
    - ``ransac_px``: RANSAC inlier threshold.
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


@dataclass(frozen=True)
class _Solution:
    T_cam_map: NDArray[np.float64]
    inliers: int
    rms: float
    points: NDArray[np.intp]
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
        self.stage_ns: dict[str, int] = {}
        m = visual_map
        self._K = m.calibration.K
        self._point_keyframes = point_keyframe_matrix(m)
        csc = self._point_keyframes.tocsc()
        self._kf_points = [
            csc.indices[csc.indptr[k] : csc.indptr[k + 1]] for k in range(m.n_keyframes)
        ]
        self._neighbours = _neighbour_lists(m)
        per_keyframe = [len(p) for p in self._kf_points]
        typical = float(np.median(per_keyframe)) if per_keyframe else 0.0
        self._reloc_min_inliers = max(
            self.config.reloc_min_inliers, math.ceil(self.config.reloc_support_fraction * typical)
        )
        self._place = PlaceIndex(m, point_keyframes=self._point_keyframes)
        self._T_base_cam = m.T_base_cam if camera_mount is None else camera_mount
        self._T_cam_base = invert_pose(self._T_base_cam)
        #: Asked (with the frame stamp) before each relocalization the interval allows; False
        #: defers it to a later frame (this one is LOST, the reason stated). A runtime sets it
        #: to share a per-frame budget among maps; ``None``: always allowed.
        self.reloc_permit: Callable[[int], bool] | None = None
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

    def reset(self, initial_pose: Pose2D | None = None) -> None:
        """Forget the tracking state; ``initial_pose`` (map frame, base_link) seeds the search."""
        self._T_cam_map: NDArray[np.float64] | None = None
        self._velocity: NDArray[np.float64] | None = None
        self._last_stamp_ns: int | None = None
        self._last_dt_ns: int | None = None
        self._local_kfs: NDArray[np.intp] = np.zeros(0, np.intp)
        self._T_map_base: NDArray[np.float64] | None = None
        self._last_reloc_ns: int | None = None
        self.stage_ns = {}
        if initial_pose is not None and self.map.n_keyframes:
            line = self.map.reference_line
            nearest = int(
                np.argmin(np.hypot(line[:, 0] - initial_pose.x, line[:, 1] - initial_pose.y))
            )
            T_map_base = yaw_pose(
                initial_pose.x, initial_pose.y, initial_pose.yaw, float(line[nearest, 2])
            )
            self._T_cam_map = invert_pose(T_map_base @ self._T_base_cam)
            self._local_kfs = np.array([nearest], dtype=np.intp)

    def _tick(self) -> int:
        return self._timer() if self._timer is not None else 0

    def _tock(self, stage: str, start: int) -> None:
        if self._timer is not None:
            self.stage_ns[stage] = self.stage_ns.get(stage, 0) + self._timer() - start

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
        if self._T_cam_map is not None:
            predicted = self._predict(stamp_ns)
            solution = self._track(features, predicted)
            if solution is None:
                error = "tracking failed"
            elif not self._close(solution.T_cam_map, predicted):
                solution, error = None, "pose jumped away from the motion model"
        if solution is None:
            # tracking just failed: relocalize at once; lost before: at the interval
            wait_ns = self._reloc_wait_ns(stamp_ns) if self._T_cam_map is None else 0
            if wait_ns > 0:
                self._lose(stamp_ns)
                return PoseEstimate.lost(
                    stamp_ns,
                    self._name,
                    self._frame,
                    f"{error}; next relocalization in {wait_ns / 1e9:.2f} s",
                )
            if self.reloc_permit is not None and not self.reloc_permit(stamp_ns):
                self._lose(stamp_ns)
                return PoseEstimate.lost(
                    stamp_ns, self._name, self._frame, f"{error}; relocalization deferred"
                )
            self._last_reloc_ns = stamp_ns
            start = self._tick()
            solution, reloc_error = self._relocalize(features)
            self._tock("relocalization", start)
            if solution is None:
                error = f"{error}; relocalization: {reloc_error}"
                self._lose(stamp_ns)
                return PoseEstimate.lost(stamp_ns, self._name, self._frame, error)
        covariance = self._planar_covariance(solution)
        sigma_m = _position_sigma(covariance)
        if sigma_m > self.config.max_position_sigma_m:
            self._lose(stamp_ns)
            return PoseEstimate.lost(
                stamp_ns,
                self._name,
                self._frame,
                f"pose too uncertain: position sigma {sigma_m:.3f} m with "
                f"{solution.inliers} inliers",
            )
        self._accept(stamp_ns, solution)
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

    def _predict(self, stamp_ns: int) -> NDArray[np.float64]:
        assert self._T_cam_map is not None
        if self._velocity is None or self._last_stamp_ns is None or not self._last_dt_ns:
            return self._T_cam_map
        ratio = min(max((stamp_ns - self._last_stamp_ns) / self._last_dt_ns, 0.0), 3.0)
        step = np.eye(4)
        step[:3, :3] = rotvec_to_matrix(matrix_to_rotvec(self._velocity[:3, :3]) * ratio)
        step[:3, 3] = self._velocity[:3, 3] * ratio
        return step @ self._T_cam_map

    def _close(self, a: NDArray[np.float64], b: NDArray[np.float64]) -> bool:
        delta = a @ invert_pose(b)
        moved = float(np.linalg.norm(invert_pose(a)[:3, 3] - invert_pose(b)[:3, 3]))
        return moved <= self.config.max_jump_m and (
            rotation_angle(delta[:3, :3]) <= self.config.max_jump_rad
        )

    def _accept(self, stamp_ns: int, solution: _Solution) -> None:
        if self._T_cam_map is not None and self._last_stamp_ns is not None:
            self._velocity = solution.T_cam_map @ invert_pose(self._T_cam_map)
            self._last_dt_ns = stamp_ns - self._last_stamp_ns
        else:
            self._velocity = None
        self._T_cam_map = solution.T_cam_map
        self._last_stamp_ns = stamp_ns
        self._local_kfs = self._keyframes_seeing(solution.points)

    def _lose(self, stamp_ns: int) -> None:
        self._T_cam_map = None
        self._velocity = None
        self._last_stamp_ns = stamp_ns
        self._T_map_base = None

    def _keyframes_seeing(self, points: NDArray[np.intp]) -> NDArray[np.intp]:
        """Keyframes that observe the most of ``points``, best first."""
        if len(points) == 0:
            return np.zeros(0, np.intp)
        csr = self._point_keyframes
        start = csr.indptr[points]
        run, position = expand_runs(csr.indptr[points + 1] - start)
        counts = np.bincount(csr.indices[start[run] + position], minlength=self.map.n_keyframes)
        order = np.argsort(-counts, kind="stable")[: self.config.local_keyframes]
        return order[counts[order] > 0].astype(np.intp)

    def _local_points(self, keyframes: NDArray[np.intp]) -> NDArray[np.intp]:
        """Points of the given keyframes and of the best keyframe's covisible neighbours."""
        if len(keyframes) == 0:
            return np.zeros(0, np.intp)
        chosen = set(keyframes.tolist())
        chosen.update(self._neighbours[int(keyframes[0])][: self.config.local_keyframes].tolist())
        return np.unique(np.concatenate([self._kf_points[k] for k in chosen])).astype(np.intp)

    def _project_and_match(
        self,
        features: StereoFeatures,
        T_cam_map: NDArray[np.float64],
        local: NDArray[np.intp],
        radius_px: float,
        octave_range: tuple[int, int],
    ) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """Map points (ids) and keypoints (rows) matched by projection with ``T_cam_map``,
        keypoints within ``octave_range`` of each point's predicted level."""
        m = self.map
        vis, matches = search_by_projection(
            features,
            T_cam_map,
            xyz_map=m.pt_xyz[local],
            normals_map=m.pt_normal[local],
            min_distance_m=m.pt_min_dist_m[local],
            max_distance_m=m.pt_max_dist_m[local],
            descriptors=m.pt_desc[local],
            scale_factor=m.scale_factor,
            n_levels=self.config.n_levels,
            radius_px=radius_px,
            octave_range=octave_range,
        )
        return local[vis.index[matches.rows]], matches.keypoints

    def _track(self, features: StereoFeatures, predicted: NDArray[np.float64]) -> _Solution | None:
        matched = self._match_and_refine(
            features,
            predicted,
            self._local_kfs,
            self.config.wide_radius_px,
            rounds=2,
            octave_range=(-1, 1),
        )
        if matched is None:
            return None
        fit, points = matched
        if int(fit.inliers.sum()) < self.config.min_inliers:
            return None  # the prediction was off: relocalization, with its stricter checks
        pose = fit.T_cam_map
        return self._refine_with_local_map(features, pose, self._keyframes_seeing(points))

    def _match_and_refine(
        self,
        features: StereoFeatures,
        pose: NDArray[np.float64],
        keyframes: NDArray[np.intp],
        radius_px: float,
        *,
        rounds: int,
        octave_range: tuple[int, int],
    ) -> tuple[PoseFit, NDArray[np.intp]] | None:
        """Project the local map of ``keyframes`` with ``pose``, match within ``radius_px``, and
        refine the pose on the matches; ``None`` with fewer than ``min_inliers`` matches."""
        local = self._local_points(keyframes)
        start = self._tick()
        points, keypoints = self._project_and_match(features, pose, local, radius_px, octave_range)
        self._tock("projection_match", start)
        if len(points) < self.config.min_inliers:
            return None
        start = self._tick()
        fit = refine_pose(
            pose,
            self.map.pt_xyz[points],
            features.keypoints_px[keypoints].astype(np.float64),
            close_right_x(features)[keypoints],
            features.octaves[keypoints],
            calibration=features.calibration,
            scale_factor=self.map.scale_factor,
            rounds=rounds,
        )
        self._tock("pnp", start)
        return fit, points

    def _ransac(
        self, features: StereoFeatures, points: NDArray[np.intp], keypoints: NDArray[np.intp]
    ) -> NDArray[np.float64] | None:
        """PnP RANSAC then LM refinement on the inliers; ``None`` below 15 inliers."""
        if len(points) < 15:
            return None
        obj = self.map.pt_xyz[points].astype(np.float64)
        img = features.keypoints_px[keypoints].astype(np.float64)
        # RANSAC draws from the thread's OpenCV RNG: seeded, a frame's pose does not depend on
        # what ran before in this thread (other maps, earlier runs, test order)
        cv2.setRNGSeed(0)
        ok, rvec, tvec, inliers = cv2.solvePnPRansac(
            obj,
            img,
            self._K,
            None,
            iterationsCount=200,
            reprojectionError=self.config.ransac_px,
            confidence=0.999,
            flags=cv2.SOLVEPNP_EPNP,
        )
        if not ok or inliers is None or len(inliers) < 15:
            return None
        idx = inliers.ravel()
        rvec, tvec = cv2.solvePnPRefineLM(obj[idx], img[idx], self._K, None, rvec, tvec)
        pose = np.eye(4)
        pose[:3, :3] = rotvec_to_matrix(np.asarray(rvec, dtype=np.float64))
        pose[:3, 3] = np.asarray(tvec, dtype=np.float64).ravel()
        return pose

    def _refine_with_local_map(
        self,
        features: StereoFeatures,
        pose: NDArray[np.float64],
        keyframes: NDArray[np.intp],
    ) -> _Solution | None:
        """Narrow projection search around ``pose``, then robust motion-only refinement."""
        matched = self._match_and_refine(
            features,
            pose,
            keyframes,
            self.config.narrow_radius_px,
            rounds=4,
            octave_range=(-1, 0),
        )
        return None if matched is None else self._solution(*matched)

    def _solution(self, fit: PoseFit, points: NDArray[np.intp]) -> _Solution | None:
        """The fit as a solution, if it has enough inliers with a small RMS error."""
        n_in = int(fit.inliers.sum())
        if n_in < self.config.min_inliers:
            return None
        inl = fit.inliers
        rms = float(np.sqrt(np.sum(fit.chi2[inl]) / np.sum(fit.components[inl])))
        if rms > self.config.max_rms:
            return None
        return _Solution(fit.T_cam_map, n_in, rms, points[fit.inliers], fit.information)

    def _relocalize(self, features: StereoFeatures) -> tuple[_Solution | None, str]:
        candidates = self._place.candidates(
            features.descriptors,
            max_candidates=self.config.reloc_candidates,
            neighbours=self._neighbours,
        )
        if not candidates:
            return None, "no keyframe recognised"
        solutions: list[_Solution] = []
        for candidate in candidates:
            pose = self._ransac(features, candidate.points, candidate.keypoints)
            if pose is None:
                continue
            keyframes = np.r_[candidate.keyframe, self._keyframes_seeing(candidate.points)]
            solution = self._refine_with_local_map(features, pose, keyframes.astype(np.intp))
            if (
                solution is not None
                and solution.inliers >= self._reloc_min_inliers
                and _position_sigma(self._planar_covariance(solution))
                <= self.config.reloc_max_position_sigma_m
            ):
                solutions.append(solution)
        if not solutions:
            return None, (
                f"no candidate reached {self._reloc_min_inliers} inliers with a position sigma "
                f"of at most {self.config.reloc_max_position_sigma_m} m"
            )
        solutions.sort(key=lambda s: -s.inliers)
        best = solutions[0]
        for other in solutions[1:]:
            if other.inliers >= 0.8 * best.inliers and not self._close(
                other.T_cam_map, best.T_cam_map
            ):
                return None, "ambiguous place: candidates disagree"
        return best, ""


def _position_sigma(covariance: NDArray[np.float64]) -> float:
    """Standard deviation (m) along the most uncertain horizontal axis of a planar covariance."""
    return math.sqrt(max(float(np.max(np.linalg.eigvalsh(covariance[:2, :2]))), 0.0))


def _neighbour_lists(visual_map: VisualMap) -> list[NDArray[np.intp]]:
    """Covisible keyframes of every keyframe, most shared points first."""
    cov = visual_map.covisibility
    result: list[NDArray[np.intp]] = []
    for k in range(visual_map.n_keyframes):
        rows = cov[(cov[:, 0] == k) | (cov[:, 1] == k)]
        other = np.where(rows[:, 0] == k, rows[:, 1], rows[:, 0])
        result.append(other[np.argsort(-rows[:, 2], kind="stable")].astype(np.intp))
    return result
