"""The ArUco localizer: map→base_link from fiducial markers seen in the left image.

One marker gives a pose through OpenCV's IPPE square solver, accepted only when its two planar
solutions are clearly distinguishable; two or more markers are solved jointly (SQPnP, then
Levenberg–Marquardt refinement) on all their corners. Any pose whose reprojection error exceeds
the threshold is LOST rather than a confident wrong pose.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from robotstack.errors import ConfigError
from robotstack.estimate import PoseEstimate, Status
from robotstack.geometry import Pose2D
from robotstack.localizer_contract import STEREO_FRAME, LocalizerContext, LocalizerSpec
from robotstack.ranges import FINITE, check_value
from robotstack.stereo import StereoFrame
from robotstack_aruco.markers import MarkerMap, load_marker_map

#: Camera optical axes (z forward, x right, y down) in base_link axes (x forward, y left, z up).
R_BASE_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class ArucoSettings:
    """Acceptance thresholds: ``max_reprojection_px`` RMS reprojection error of the corners;
    ``min_marker_px`` smallest accepted marker side in the image; ``min_ambiguity_ratio`` how much
    worse the second IPPE solution must fit than the first for a single marker to be trusted."""

    max_reprojection_px: float = 2.0
    min_marker_px: float = 20.0
    min_ambiguity_ratio: float = 3.0


def _mount_from(spec: LocalizerSpec, context: LocalizerContext) -> NDArray[np.float64]:
    mount = context.resources.get("camera_mount")
    if mount is not None:
        array = np.asarray(mount, dtype=np.float64)
        if array.shape != (4, 4):
            raise ConfigError("camera_mount resource must be a 4x4 transform", source=spec.source)
        return array
    height = spec.options.get("camera_height_m", 0.0)
    check_value(height, FINITE, "camera_height_m", source=spec.source)
    mount_default = np.eye(4)
    mount_default[:3, :3] = R_BASE_OPTICAL
    mount_default[2, 3] = float(height)
    return mount_default


class ArucoLocalizer:
    """Localizer instance: ``spec.options["markers"]`` names the marker map file; the estimates'
    frame is ``spec.options["frame"]`` (default: the instance name)."""

    def __init__(self, spec: LocalizerSpec, context: LocalizerContext) -> None:
        self._name = spec.name
        frame = spec.options.get("frame", spec.name)
        if not isinstance(frame, str) or not frame:
            raise ConfigError("must be a non-empty string", source=spec.source, field="frame")
        self._frame = frame
        self.marker_map: MarkerMap = load_marker_map(spec.path_option("markers"))
        self._T_base_cam = _mount_from(spec, context)
        self._T_cam_base = np.linalg.inv(self._T_base_cam)
        self.settings = ArucoSettings()
        parameters = cv2.aruco.DetectorParameters()
        parameters.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self._detector = cv2.aruco.ArucoDetector(self.marker_map.aruco_dictionary(), parameters)

    @property
    def name(self) -> str:
        return self._name

    @property
    def frame(self) -> str:
        return self._frame

    def reset(self, initial_pose: Pose2D | None = None) -> None:
        """Stateless per frame: nothing to forget."""

    def update(self, stamp_ns: int, inputs: Mapping[str, object]) -> PoseEstimate:
        """Localize from the markers in the left image of the ``stereo_frame`` input."""
        frame = inputs.get(STEREO_FRAME)
        if not isinstance(frame, StereoFrame):
            return PoseEstimate.lost(stamp_ns, self._name, self._frame, "no stereo frame")
        corners, ids, _ = self._detector.detectMarkers(frame.left)
        known = (
            []
            if ids is None
            else [
                (int(i), np.asarray(c, dtype=np.float64).reshape(4, 2))
                for i, c in zip(ids.ravel(), corners, strict=True)
                if int(i) in self.marker_map.markers
            ]
        )
        known = [(i, c) for i, c in known if _side_px(c) >= self.settings.min_marker_px]
        if not known:
            return PoseEstimate.lost(frame.stamp_ns, self._name, self._frame, "no known marker")
        K = frame.calibration.K
        solved = self._solve(known, K)
        if isinstance(solved, str):
            return PoseEstimate.lost(frame.stamp_ns, self._name, self._frame, solved)
        T_map_cam, rms = solved
        T_map_base = T_map_cam @ self._T_cam_base
        yaw = math.atan2(T_map_base[1, 0], T_map_base[0, 0])
        return PoseEstimate(
            frame.stamp_ns,
            self._name,
            self._frame,
            Status.OK,
            Pose2D(T_map_base[0, 3], T_map_base[1, 3], yaw),
            quality=float(len(known)),
            error=None if rms < 1.0 else f"reprojection {rms:.2f} px",
        )

    def _solve(
        self, known: list[tuple[int, NDArray[np.float64]]], K: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], float] | str:
        dist = np.zeros(5)
        object_points = np.vstack([self.marker_map.markers[i].corners_map() for i, _ in known])
        image_points = np.vstack([c for _, c in known]).astype(np.float64)
        if len(known) == 1:
            marker = self.marker_map.markers[known[0][0]]
            h = marker.size_m / 2.0
            local = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
            count, rvecs, tvecs, errors = cv2.solvePnPGeneric(
                local, image_points, K, dist, flags=cv2.SOLVEPNP_IPPE_SQUARE
            )
            if count < 1:
                return "single-marker PnP failed"
            errs = np.asarray(errors).ravel()
            if count > 1 and errs[1] < self.settings.min_ambiguity_ratio * max(errs[0], 1e-3):
                return "single marker pose is ambiguous"
            T_cam_marker = _transform(rvecs[0], tvecs[0])
            T_map_cam = marker.T_map_marker @ np.linalg.inv(T_cam_marker)
        else:
            ok, rvec, tvec = cv2.solvePnP(
                object_points, image_points, K, dist, flags=cv2.SOLVEPNP_SQPNP
            )
            if not ok:
                return "multi-marker PnP failed"
            rvec, tvec = cv2.solvePnPRefineLM(object_points, image_points, K, dist, rvec, tvec)
            T_map_cam = np.linalg.inv(_transform(rvec, tvec))
        T_cam_map = np.linalg.inv(T_map_cam)
        rvec_all, _ = cv2.Rodrigues(T_cam_map[:3, :3])
        projected, _ = cv2.projectPoints(object_points, rvec_all, T_cam_map[:3, 3], K, dist)
        rms = float(np.sqrt(np.mean(np.sum((projected.reshape(-1, 2) - image_points) ** 2, 1))))
        if rms > self.settings.max_reprojection_px:
            return f"reprojection error {rms:.2f} px exceeds {self.settings.max_reprojection_px}"
        return T_map_cam, rms


def _transform(rvec: object, tvec: object) -> NDArray[np.float64]:
    T = np.eye(4)
    T[:3, :3] = np.asarray(cv2.Rodrigues(np.asarray(rvec, dtype=np.float64))[0])
    T[:3, 3] = np.asarray(tvec, dtype=np.float64).ravel()
    return T


def _side_px(corners: NDArray[np.float64]) -> float:
    return float(np.min(np.linalg.norm(np.roll(corners, -1, axis=0) - corners, axis=1)))
