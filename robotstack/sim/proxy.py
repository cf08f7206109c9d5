"""A map-free localization proxy: how well does a view under one condition match another?

ORB features of the view at a route station under the *map* condition get their true 3D
position from the renderer's depth; the view a little further on under the *query* condition is
matched to them (Lowe's ratio test) and its camera pose solved by PnP with RANSAC. The inlier
count says how much of the map a localizer could still use; the position error whether the pose
is right. It needs no map builder, so the simulator can check on its own that conditions change
the window side and leave the far side alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from robotstack.sim.renderer import StereoRenderer

MAX_DEPTH_M = 8.0
MIN_DEPTH_M = 0.5


@dataclass(frozen=True)
class ProxyResult:
    """PnP inliers of the query view against the map view's points, and the camera position
    error (m; ``inf`` when PnP found no pose)."""

    inliers: int
    position_error_m: float


class LocalizationProxy:
    """See the module docstring; ``route`` names the route whose stations are used and
    ``step_m`` how far the query view lies beyond the map view."""

    def __init__(self, renderer: StereoRenderer, *, route: str = "loop", step_m: float = 0.3):
        self.renderer = renderer
        self.route = renderer.world.route(route)
        self.step_m = step_m
        self._orb = cv2.ORB.create(nfeatures=1500, scaleFactor=1.2, nlevels=8)
        self._matcher = cv2.BFMatcher(cv2.NORM_HAMMING)

    def map_points(
        self, station_m: float, condition: int | str
    ) -> tuple[NDArray[np.float64], NDArray[np.uint8]]:
        """World points (N, 3) and ORB descriptors (N, 32) of the view at ``station_m``."""
        world = self.renderer.world
        view = self.renderer.render_view(self.route.pose_at(station_m), world.condition(condition))
        keypoints, descriptors = self._orb.detectAndCompute(view.left, None)
        if descriptors is None:
            return np.zeros((0, 3)), np.zeros((0, 32), np.uint8)
        depth = view.clean_left.depth_m()
        cal = self.renderer.calibration
        points, kept = [], []
        for keypoint, descriptor in zip(keypoints, descriptors, strict=True):
            u, v = keypoint.pt
            z = float(depth[int(v), int(u)])
            if MIN_DEPTH_M < z < MAX_DEPTH_M:
                camera = np.array([(u - cal.cx) / cal.fx * z, (v - cal.cy) / cal.fy * z, z, 1.0])
                points.append((view.T_world_cam @ camera)[:3])
                kept.append(descriptor)
        return np.array(points).reshape(-1, 3), np.array(kept, np.uint8).reshape(-1, 32)

    def localize(
        self,
        station_m: float,
        condition: int | str,
        points: NDArray[np.float64],
        descriptors: NDArray[np.uint8],
    ) -> ProxyResult:
        """Match the view ``step_m`` beyond ``station_m`` under ``condition`` to the map."""
        world = self.renderer.world
        pose = self.route.pose_at(station_m + self.step_m)
        view = self.renderer.render_view(pose, world.condition(condition), sequence=99)
        keypoints, query = self._orb.detectAndCompute(view.left, None)
        if query is None or len(descriptors) < 2:
            return ProxyResult(0, np.inf)
        pairs = self._matcher.knnMatch(query, descriptors, k=2)
        good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < 0.8 * p[1].distance]
        if len(good) < 6:
            return ProxyResult(0, np.inf)
        obj = points[[m.trainIdx for m in good]]
        img = np.array([keypoints[m.queryIdx].pt for m in good])
        # RANSAC draws from the thread's OpenCV RNG: seeded, a frame's pose does not depend on
        # what ran before in this thread (other maps, earlier runs, test order)
        cv2.setRNGSeed(0)
        ok, rvec, tvec, inliers = cv2.solvePnPRansac(
            obj,
            img,
            self.renderer.calibration.K,
            None,
            reprojectionError=3.0,
            iterationsCount=300,
        )
        if not ok or inliers is None:
            return ProxyResult(0, np.inf)
        rotation, _ = cv2.Rodrigues(rvec)
        centre = -rotation.T @ tvec.ravel()
        return ProxyResult(len(inliers), float(np.linalg.norm(centre - view.T_world_cam[:3, 3])))

    def table(
        self, stations_m: tuple[float, ...], conditions: list[int]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Mean inliers and worst position error (m) over ``stations_m`` of every
        (map condition, query condition) pair: two (C, C) arrays, rows = map."""
        size = len(conditions)
        inliers = np.zeros((size, size))
        worst = np.zeros((size, size))
        for station in stations_m:
            for i, map_condition in enumerate(conditions):
                points, descriptors = self.map_points(station, map_condition)
                for j, query_condition in enumerate(conditions):
                    result = self.localize(station, query_condition, points, descriptors)
                    inliers[i, j] += result.inliers / len(stations_m)
                    worst[i, j] = max(worst[i, j], result.position_error_m)
        return inliers, worst
