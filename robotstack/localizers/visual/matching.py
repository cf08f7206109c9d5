"""Projection-guided matching of map points to a frame's keypoints (shared by mapper and localizer).

ORB-SLAM2's ``SearchByProjection``: map points are projected with a predicted camera pose, and
each is compared only with the keypoints inside a radius around its projection whose octave is
near the octave the point is predicted at; the best keypoint wins when its Hamming distance is
below a threshold and clearly below the second best (ratio test); a keypoint takes at most one
point, the closest in descriptor space. No brute-force matching of all descriptors.

Typical use::

    vis = visible_points(T_cam_map, xyz, normals_map=normals, min_distance_m=dmin,
                         max_distance_m=dmax, calibration=calibration,
                         scale_factor=1.2, n_levels=8)
    m = match_by_projection(features, features.grid, vis.uv_px, point_desc[vis.index],
                            radius_px=4.0 * scale ** vis.octave, predicted_octave=vis.octave)
    # m.rows index into vis.index, m.keypoints into the features

Frames: ``T_cam_map`` maps map-frame points (m) into the camera optical frame (z forward).
Pixels: x right, y down.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from robotstack.localizers.visual.frontend import hamming_rows
from robotstack.localizers.visual.keypoint_grid import KeypointGrid
from robotstack.localizers.visual.model import StereoFeatures
from robotstack.stereo import StereoCalibration

#: ORB-SLAM2's TH_HIGH / TH_LOW Hamming thresholds (of 256 bits).
HAMMING_HIGH = 100
HAMMING_LOW = 50
#: Bits of an ORB descriptor (the largest Hamming distance).
HAMMING_BITS = 256


@dataclass(frozen=True)
class Projection:
    """Points projected into a camera: ``uv_px`` (N, 2), ``depth_m`` (N,) camera z, and
    ``right_u_px`` (N,) the x the point would have in the right image."""

    uv_px: NDArray[np.float64]
    depth_m: NDArray[np.float64]
    right_u_px: NDArray[np.float64]


def project(
    T_cam_map: NDArray[np.float64], xyz_map: NDArray[np.float64], calibration: StereoCalibration
) -> Projection:
    """Project (N, 3) map-frame points (m) into the rectified left image of a stereo camera."""
    pc = xyz_map @ T_cam_map[:3, :3].T + T_cam_map[:3, 3]
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_z = 1.0 / z
        u = calibration.fx * pc[:, 0] * inv_z + calibration.cx
        v = calibration.fy * pc[:, 1] * inv_z + calibration.cy
        right_u = u - calibration.fx * calibration.baseline_m * inv_z
    return Projection(np.stack([u, v], axis=1), z, right_u)


def predict_octave(
    distance_m: NDArray[np.float64],
    max_distance_m: NDArray[np.float32] | NDArray[np.float64],
    scale_factor: float,
    n_levels: int,
) -> NDArray[np.int64]:
    """Pyramid level a point is expected at from its distance (ORB-SLAM2 ``PredictScale``)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.asarray(max_distance_m, dtype=np.float64) / distance_m
        level = np.ceil(np.log(ratio) / np.log(scale_factor))
    clipped = np.clip(np.nan_to_num(level, nan=0.0), 0, n_levels - 1)
    return np.asarray(clipped, dtype=np.int64)


@dataclass(frozen=True)
class VisiblePoints:
    """Map points that pass the visibility tests for one camera pose.

    ``index`` (V,) rows of the input points; ``uv_px`` (V, 2), ``right_u_px`` (V,) their
    projections; ``octave`` (V,) predicted pyramid level; ``view_cos`` (V,) cosine between the
    viewing ray and the point's mean viewing direction.
    """

    index: NDArray[np.intp]
    uv_px: NDArray[np.float64]
    right_u_px: NDArray[np.float64]
    octave: NDArray[np.int64]
    view_cos: NDArray[np.float64]


def visible_points(
    T_cam_map: NDArray[np.float64],
    xyz_map: NDArray[np.float64],
    *,
    normals_map: NDArray[np.float32] | NDArray[np.float64],
    min_distance_m: NDArray[np.float32] | NDArray[np.float64],
    max_distance_m: NDArray[np.float32] | NDArray[np.float64],
    calibration: StereoCalibration,
    scale_factor: float,
    n_levels: int,
    min_view_cos: float = 0.5,
    margin_px: float = 0.0,
) -> VisiblePoints:
    """ORB-SLAM2's ``isInFrustum``: in front of the camera, inside the image (with a margin),
    within the point's scale-invariance distance range and seen from within 60° (``min_view_cos``)
    of its mean viewing direction."""
    proj = project(T_cam_map, xyz_map, calibration)
    u, v = proj.uv_px[:, 0], proj.uv_px[:, 1]
    with np.errstate(invalid="ignore"):
        ok = (
            (proj.depth_m > 0.0)
            & (u >= margin_px)
            & (u < calibration.width - margin_px)
            & (v >= margin_px)
            & (v < calibration.height - margin_px)
        )
    centre = -T_cam_map[:3, :3].T @ T_cam_map[:3, 3]
    ray = xyz_map - centre
    dist = np.linalg.norm(ray, axis=1)
    ok &= (dist >= 0.8 * min_distance_m) & (dist <= 1.2 * max_distance_m)
    with np.errstate(invalid="ignore", divide="ignore"):
        view_cos = np.einsum("ij,ij->i", ray, normals_map) / dist
    ok &= view_cos >= min_view_cos
    index = np.flatnonzero(ok)
    return VisiblePoints(
        index=index,
        uv_px=proj.uv_px[index],
        right_u_px=proj.right_u_px[index],
        octave=predict_octave(dist[index], max_distance_m[index], scale_factor, n_levels),
        view_cos=view_cos[index],
    )


@dataclass(frozen=True)
class Matches:
    """Accepted matches: ``rows`` (K,) index into the queried points, ``keypoints`` (K,) into the
    frame's keypoints, ``distance`` (K,) Hamming distance (bits)."""

    rows: NDArray[np.intp]
    keypoints: NDArray[np.intp]
    distance: NDArray[np.int32]

    def __len__(self) -> int:
        return len(self.rows)


def best_unique(
    query: NDArray[np.intp],
    keypoint: NDArray[np.intp],
    distance: NDArray[np.int32],
    *,
    max_hamming: int,
    ratio: float,
) -> Matches:
    """From candidate pairs, each query's best keypoint (distance ≤ ``max_hamming``, best <
    ``ratio`` × second best of that query), then each keypoint's best query."""
    if len(query) == 0:
        empty = np.zeros(0, np.intp)
        return Matches(empty, empty, np.zeros(0, np.int32))
    # (query, keypoint) pairs are unique, so one integer key sorts by query, then distance,
    # then keypoint: a deterministic order whatever order the candidates came in
    n_kp = int(keypoint.max()) + 1
    bits = HAMMING_BITS + 1
    order = np.argsort((query.astype(np.int64) * bits + distance) * n_kp + keypoint)
    query, keypoint, distance = query[order], keypoint[order], distance[order]
    new_group = np.r_[True, query[1:] != query[:-1]]
    starts = np.flatnonzero(new_group)
    best = distance[starts]
    has_second = np.r_[starts[1:], len(query)] - starts > 1
    second_idx = np.minimum(starts + 1, len(query) - 1)
    second = np.where(has_second, distance[second_idx], np.iinfo(np.int32).max)
    accept = (best <= max_hamming) & (best < ratio * second.astype(np.float64))
    q, k, d = query[starts][accept], keypoint[starts][accept], best[accept]
    order = np.argsort((k.astype(np.int64) * bits + d) * (int(query.max()) + 1) + q)
    q, k, d = q[order], k[order], d[order]
    first_of_keypoint = np.r_[True, k[1:] != k[:-1]][: len(k)]
    return Matches(q[first_of_keypoint], k[first_of_keypoint], d[first_of_keypoint])


def nearest_two(
    query: NDArray[np.uint8], train: NDArray[np.uint8]
) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.int32]]:
    """Brute-force candidate pairs for :func:`best_unique`: each query row's two nearest
    ``train`` rows by Hamming distance, as (query rows, train rows, distances); no pairs when
    ``train`` has fewer than two rows or ``query`` none."""
    if len(train) < 2 or len(query) == 0:
        return np.zeros(0, np.intp), np.zeros(0, np.intp), np.zeros(0, np.int32)
    distance, nearest = cv2.batchDistance(
        np.ascontiguousarray(query),
        np.ascontiguousarray(train),
        cv2.CV_32S,
        normType=cv2.NORM_HAMMING,
        K=2,
    )
    return (
        np.repeat(np.arange(len(query), dtype=np.intp), 2),
        nearest.ravel().astype(np.intp),
        distance.ravel().astype(np.int32),
    )


def match_descriptors(
    query: NDArray[np.uint8],
    train: NDArray[np.uint8],
    *,
    max_hamming: int,
    ratio: float,
) -> Matches:
    """Brute-force descriptor matching (no geometry): :func:`nearest_two`, then
    :func:`best_unique` (nearest ≤ ``max_hamming`` and below ``ratio`` × the second nearest;
    each train row to its closest query). ``Matches.rows`` index ``query``,
    ``Matches.keypoints`` index ``train``."""
    return best_unique(*nearest_two(query, train), max_hamming=max_hamming, ratio=ratio)


def match_by_projection(
    features: StereoFeatures,
    grid: KeypointGrid,
    uv_px: NDArray[np.float64],
    descriptors: NDArray[np.uint8],
    *,
    radius_px: NDArray[np.float64] | float,
    predicted_octave: NDArray[np.int64] | None = None,
    octave_range: tuple[int, int] = (-1, 1),
    right_u_px: NDArray[np.float64] | None = None,
    max_hamming: int = HAMMING_HIGH,
    ratio: float = 0.8,
    exclude_keypoints: NDArray[np.bool_] | None = None,
) -> Matches:
    """Match projected points (``uv_px`` (N, 2), ``descriptors`` (N, 32)) to the frame.

    - ``radius_px``: search radius (px) per point or for all (ORB-SLAM2 scales it by the
      predicted octave's scale: pass ``r * scale_factor ** octave``).
    - ``predicted_octave``/``octave_range``: keypoints must lie between the predicted level
      plus ``octave_range[0]`` and plus ``octave_range[1]`` (no octave filter when ``None``);
      ORB-SLAM2 takes ±1 around the last frame's level when tracking the motion model and
      ``(-1, 0)`` when searching the local map.
    - ``right_u_px``: when given, keypoints with a stereo match must also agree in the right
      image within the radius (ORB-SLAM2's stereo check).
    - ``exclude_keypoints``: (M,) mask of keypoints already taken (skipped).
    """
    n = len(uv_px)
    radius = np.broadcast_to(np.asarray(radius_px, dtype=np.float64), (n,))
    if predicted_octave is None:
        lo = np.zeros(n, np.int64)
        hi = np.full(n, np.iinfo(np.int64).max)
    else:
        lo = predicted_octave + octave_range[0]
        hi = predicted_octave + octave_range[1]
    query, keypoint = grid.candidates(uv_px, radius, lo, hi)
    if exclude_keypoints is not None:
        keep = ~exclude_keypoints[keypoint]
        query, keypoint = query[keep], keypoint[keep]
    if right_u_px is not None:
        kp_right = features.right_x_px[keypoint]
        stereo_ok = ~np.isfinite(kp_right) | (np.abs(kp_right - right_u_px[query]) <= radius[query])
        query, keypoint = query[stereo_ok], keypoint[stereo_ok]
    distance = hamming_rows(descriptors[query], features.descriptors[keypoint])
    return best_unique(query, keypoint, distance, max_hamming=max_hamming, ratio=ratio)


def search_by_projection(
    features: StereoFeatures,
    T_cam_map: NDArray[np.float64],
    *,
    xyz_map: NDArray[np.float64],
    normals_map: NDArray[np.float32] | NDArray[np.float64],
    min_distance_m: NDArray[np.float32] | NDArray[np.float64],
    max_distance_m: NDArray[np.float32] | NDArray[np.float64],
    descriptors: NDArray[np.uint8],
    scale_factor: float,
    n_levels: int,
    radius_px: float,
    octave_range: tuple[int, int] = (-1, 1),
    max_hamming: int = HAMMING_HIGH,
    ratio: float = 0.8,
) -> tuple[VisiblePoints, Matches]:
    """ORB-SLAM2's ``SearchByProjection`` of a set of map points (row-aligned arrays: map-frame
    positions (m), mean viewing directions, scale-invariance distances (m), descriptors) into a
    frame seen with ``T_cam_map``: :func:`visible_points`, then :func:`match_by_projection` on
    the frame's grid within ``radius_px`` × the predicted octave's scale, with the stereo check
    (``max_hamming`` and ``ratio`` as there).
    ``Matches.rows`` index into ``VisiblePoints.index``, which indexes the given points."""
    vis = visible_points(
        T_cam_map,
        xyz_map,
        normals_map=normals_map,
        min_distance_m=min_distance_m,
        max_distance_m=max_distance_m,
        calibration=features.calibration,
        scale_factor=scale_factor,
        n_levels=n_levels,
    )
    matches = match_by_projection(
        features,
        features.grid,
        vis.uv_px,
        descriptors[vis.index],
        radius_px=radius_px * np.power(scale_factor, vis.octave, dtype=np.float64),
        predicted_octave=vis.octave,
        octave_range=octave_range,
        right_u_px=vis.right_u_px,
        max_hamming=max_hamming,
        ratio=ratio,
    )
    return vis, matches
