"""How much each condition's appearance differs per side: a map-free localization proxy.

For stations on the far (south) leg and the window (north) leg of the office loop: ORB features
of the view under the "map" condition get their true 3D position from the renderer's depth; the
view 0.3 m further on under the "query" condition is matched to them (ratio test) and its camera
pose solved by PnP RANSAC. Prints, per side, the mean inlier count and position error (m) of
every map x query pair. A matched pair should keep hundreds of inliers everywhere; a mismatched
pair should collapse on the window side and not on the far side.

    .venv/bin/python benchmarks/sim_conditions.py
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from robotstack.sim.renderer import StereoRenderer
from robotstack.sim.world import load_world

SIDES = {"far (south leg)": (6.0, 10.0, 14.0), "window (north leg)": (28.0, 32.0, 36.0, 40.0)}
ORB = cv2.ORB_create(nfeatures=1500, scaleFactor=1.2, nlevels=8)
MATCHER = cv2.BFMatcher(cv2.NORM_HAMMING)


def map_points(
    renderer: StereoRenderer, station: float, condition: int
) -> tuple[NDArray[np.float64], NDArray[np.uint8]]:
    world = renderer.world
    view = renderer.render_view(world.route("loop").pose_at(station), world.condition(condition))
    keypoints, descriptors = ORB.detectAndCompute(view.left, None)
    depth = view.clean_left.depth_m()
    cal = renderer.calibration
    points, kept = [], []
    for keypoint, descriptor in zip(keypoints, descriptors, strict=True):
        u, v = keypoint.pt
        z = float(depth[int(v), int(u)])
        if 0.5 < z < 8.0:
            camera = np.array([(u - cal.cx) / cal.fx * z, (v - cal.cy) / cal.fy * z, z, 1.0])
            points.append((view.T_world_cam @ camera)[:3])
            kept.append(descriptor)
    return np.array(points), np.array(kept)


def localize(
    renderer: StereoRenderer,
    station: float,
    condition: int,
    points: NDArray[np.float64],
    descriptors: NDArray[np.uint8],
) -> tuple[int, float]:
    world = renderer.world
    pose = world.route("loop").pose_at(station + 0.3)
    view = renderer.render_view(pose, world.condition(condition), sequence=99)
    keypoints, query = ORB.detectAndCompute(view.left, None)
    if query is None or len(descriptors) < 2:
        return 0, float("nan")
    pairs = MATCHER.knnMatch(query, descriptors, k=2)
    good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < 0.8 * p[1].distance]
    if len(good) < 6:
        return 0, float("nan")
    obj = points[[m.trainIdx for m in good]]
    img = np.array([keypoints[m.queryIdx].pt for m in good])
    ok, rvec, tvec, inliers = cv2.solvePnPRansac(
        obj, img, renderer.calibration.K, None, reprojectionError=3.0, iterationsCount=300
    )
    if not ok or inliers is None:
        return 0, float("nan")
    rotation, _ = cv2.Rodrigues(rvec)
    centre = -rotation.T @ tvec.ravel()
    return len(inliers), float(np.linalg.norm(centre - view.T_world_cam[:3, 3]))


def main() -> None:
    cv2.setNumThreads(1)
    world = load_world("office")
    renderer = StereoRenderer(world, seed=1)
    ids = [c.id for c in world.conditions]
    for side, stations in SIDES.items():
        inliers = np.zeros((len(ids), len(ids)))
        errors = np.zeros((len(ids), len(ids)))
        for station in stations:
            for i, map_condition in enumerate(ids):
                points, descriptors = map_points(renderer, station, map_condition)
                for j, query_condition in enumerate(ids):
                    count, error = localize(renderer, station, query_condition, points, descriptors)
                    inliers[i, j] += count / len(stations)
                    errors[i, j] = max(errors[i, j], error if np.isfinite(error) else np.inf)
        print(f"\n{side}: mean PnP inliers (max position error, m); rows map, columns query")
        print("        " + "".join(f"   query {q:<10d}" for q in ids))
        for i, m in enumerate(ids):
            cells = "".join(
                f"  {inliers[i, j]:6.0f} ({errors[i, j]:5.2f})  " for j in range(len(ids))
            )
            print(f"map {m}  {cells}")


if __name__ == "__main__":
    main()
