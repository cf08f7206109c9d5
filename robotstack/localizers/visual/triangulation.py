"""Two-view geometry of new map points (ORB-SLAM2's ``LocalMapping::CreateNewMapPoints``).

For two keyframes (left cameras ``T_map_cam1``, ``T_map_cam2``) and matched keypoints:

- :func:`fundamental_matrix`: ``F12`` with ``x1ᵀ F12 x2 = 0`` for homogeneous pixels;
  :func:`epipolar_lines` the lines in image 2 (for the matcher's band test,
  :mod:`.epipolar_matching`).
- :func:`wide_enough`: a pair is worth triangulating when its camera centres are at least a
  stereo baseline apart and the baseline is at least ``min_baseline_depth_ratio`` of the
  second keyframe's median scene depth (:func:`median_depth_m`).
- :func:`triangulate_pairs`: the linear (DLT) triangulation of each match, or the stereo
  point of one keyframe where its stereo match has more parallax than the two rays, then the
  checks (:class:`TriangulationChecks`): parallax, positive depth in both cameras,
  reprojection within a chi-square bound scaled by the octave's ``sigma² = scale²ᵒᶜᵗᵃᵛᵉ``
  (2 degrees of freedom mono, 3 with a stereo match: any, as ORB-SLAM2's ``mvuRight``, the far
  ones too, whose disparity then rejects a wrong match along the epipolar line), scale
  consistency (ratio of
  the distances to the two centres against the ratio of the octaves' scales).

Frames: ``T_map_cam`` maps the camera optical frame (z forward, x right, y down) into the map;
points are returned in the map frame. Units: metres, pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from robotstack.localizers.visual.geometry3d import Matrix4, invert_pose, transform_points
from robotstack.localizers.visual.matching import project
from robotstack.localizers.visual.model import StereoFeatures, camera_points
from robotstack.stereo import StereoCalibration


@dataclass(frozen=True)
class TriangulationChecks:
    """Thresholds of :func:`triangulate_pairs` (ORB-SLAM2's values).

    - ``max_cos_parallax``: two monocular rays need an angle whose cosine is below this.
    - ``chi2_mono`` / ``chi2_stereo``: reprojection bound (px², times the octave's sigma²) of
      an observation without / with a stereo match (95 % of chi-square, 2 and 3 dof).
    - ``scale_ratio_factor``: the ratio of the point's distances to the two camera centres may
      differ from the ratio of the two octaves' scales by this times the pyramid scale factor.
    """

    max_cos_parallax: float = 0.9998
    chi2_mono: float = 5.991
    chi2_stereo: float = 7.8
    scale_ratio_factor: float = 1.5


@dataclass(frozen=True)
class View:
    """One keyframe of a pair: its features and its left camera's pose ``T_map_cam``."""

    features: StereoFeatures
    T_map_cam: Matrix4


@dataclass(frozen=True)
class Triangulated:
    """Result of :func:`triangulate_pairs`, one row per match: ``xyz_map`` (N, 3) the point
    (m, map frame; meaningful where ``ok``), ``ok`` (N,) it passed every check,
    ``from_stereo`` (N,) it came from one keyframe's stereo depth, not from the two rays."""

    xyz_map: NDArray[np.float64]
    ok: NDArray[np.bool_]
    from_stereo: NDArray[np.bool_]


def stereo_cos_parallax(depth_baselines: float) -> float:
    """Cosine of the parallax of a stereo match at ``depth_baselines`` (depth in baselines):
    ``cos(2 atan(1 / (2 depth_baselines)))``, the angle between the two eyes' rays."""
    return float(np.cos(2.0 * np.arctan2(1.0, 2.0 * depth_baselines)))


def _intrinsics(calibration: StereoCalibration) -> NDArray[np.float64]:
    c = calibration
    return np.array([[c.fx, 0.0, c.cx], [0.0, c.fy, c.cy], [0.0, 0.0, 1.0]])


def _skew(v: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def fundamental_matrix(
    T_map_cam1: Matrix4,
    T_map_cam2: Matrix4,
    calibration1: StereoCalibration,
    calibration2: StereoCalibration,
) -> NDArray[np.float64]:
    """``F12`` (3, 3) of two left cameras: ``[u1, v1, 1] F12 [u2, v2, 1]ᵀ = 0`` for the pixels
    of one scene point (``E12 = [t12]ₓ R12`` with ``x1 = R12 x2 + t12``)."""
    T12 = invert_pose(T_map_cam1) @ T_map_cam2
    E12 = _skew(T12[:3, 3]) @ T12[:3, :3]
    K1_inv = np.linalg.inv(_intrinsics(calibration1))
    K2_inv = np.linalg.inv(_intrinsics(calibration2))
    F12: NDArray[np.float64] = K1_inv.T @ E12 @ K2_inv
    return F12


def epipolar_lines(F12: NDArray[np.float64], uv1_px: NDArray[np.floating]) -> NDArray[np.float64]:
    """(N, 3) lines ``(a, b, c)`` in image 2 of the pixels ``uv1_px`` (N, 2) of image 1,
    scaled so that ``a u2 + b v2 + c`` is the distance (px) of ``(u2, v2)`` from the line."""
    x1 = np.column_stack([np.asarray(uv1_px, np.float64), np.ones(len(uv1_px))])
    lines = x1 @ F12
    norm = np.maximum(np.hypot(lines[:, 0], lines[:, 1]), 1e-12)
    result: NDArray[np.float64] = lines / norm[:, None]
    return result


def median_depth_m(T_map_cam: Matrix4, xyz_map: NDArray[np.float64]) -> float:
    """Median camera-z (m) of the points ``xyz_map`` (N, 3) seen from ``T_map_cam``
    (ORB-SLAM2's ``ComputeSceneMedianDepth``); NaN without points."""
    if len(xyz_map) == 0:
        return float("nan")
    return float(np.median(transform_points(invert_pose(T_map_cam), xyz_map)[:, 2]))


def wide_enough(
    T_map_cam1: Matrix4,
    T_map_cam2: Matrix4,
    *,
    stereo_baseline_m: float,
    median_depth2_m: float,
    min_baseline_depth_ratio: float = 0.01,
) -> bool:
    """Whether two keyframes are far enough apart to triangulate between: centres at least
    ``stereo_baseline_m`` apart (ORB-SLAM2's stereo test: closer, stereo does better) and at
    least ``min_baseline_depth_ratio`` × the second keyframe's median scene depth (its
    monocular test; passes when that depth is unknown)."""
    baseline = float(np.linalg.norm(T_map_cam2[:3, 3] - T_map_cam1[:3, 3]))
    if baseline < stereo_baseline_m:
        return False
    if not np.isfinite(median_depth2_m):
        return True
    return baseline >= min_baseline_depth_ratio * median_depth2_m


def triangulate_linear(
    T_cam1_map: Matrix4,
    T_cam2_map: Matrix4,
    xn1: NDArray[np.float64],
    xn2: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Linear (DLT) triangulation: the map-frame points (N, 3) whose projections into the two
    cameras (``T_cam_map``: map → camera) are the normalised image points ``xn1``, ``xn2``
    (N, 2: ``((u - cx) / fx, (v - cy) / fy)``); a row is NaN where the solution is at
    infinity."""
    P1, P2 = T_cam1_map[:3], T_cam2_map[:3]
    A = np.stack(
        [
            xn1[:, :1] * P1[2] - P1[0],
            xn1[:, 1:] * P1[2] - P1[1],
            xn2[:, :1] * P2[2] - P2[0],
            xn2[:, 1:] * P2[2] - P2[1],
        ],
        axis=1,
    )
    _, _, vt = np.linalg.svd(A)
    h = vt[:, -1, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        xyz: NDArray[np.float64] = h[:, :3] / h[:, 3:]
    xyz[np.abs(h[:, 3]) < 1e-12] = np.nan
    return xyz


def _normalised(f: StereoFeatures, rows: NDArray[np.intp]) -> NDArray[np.float64]:
    c = f.calibration
    uv = f.keypoints_px[rows].astype(np.float64)
    return np.column_stack([(uv[:, 0] - c.cx) / c.fx, (uv[:, 1] - c.cy) / c.fy])


def _reprojection_ok(
    f: StereoFeatures,
    rows: NDArray[np.intp],
    T_cam_map: Matrix4,
    xyz_map: NDArray[np.float64],
    checks: TriangulationChecks,
) -> NDArray[np.bool_]:
    """In front of the camera and within the chi-square bound of keypoints ``rows`` (the right
    image's residual too where the keypoint has any stereo match)."""
    proj = project(T_cam_map, xyz_map, f.calibration)
    uv = f.keypoints_px[rows].astype(np.float64)
    right = f.right_x_px[rows].astype(np.float64)
    stereo = np.isfinite(right)
    with np.errstate(invalid="ignore"):
        err2 = np.sum((proj.uv_px - uv) ** 2, axis=1)
        err2 = err2 + np.where(stereo, (proj.right_u_px - right) ** 2, 0.0)
        sigma2 = np.power(f.scale_factor, 2.0 * f.octaves[rows].astype(np.float64))
        bound = np.where(stereo, checks.chi2_stereo, checks.chi2_mono) * sigma2
        ok: NDArray[np.bool_] = (proj.depth_m > 0.0) & (err2 <= bound)
    return ok


def triangulate_pairs(
    view1: View,
    rows1: NDArray[np.intp],
    view2: View,
    rows2: NDArray[np.intp],
    checks: TriangulationChecks | None = None,
) -> Triangulated:
    """New points from matches ``rows1[i]`` of keyframe 1 ↔ ``rows2[i]`` of keyframe 2 (see
    the module docstring). A keypoint with a trusted stereo match (front-end depth) has a
    stereo parallax ``2 atan(b / 2z)``; where one of those exceeds the parallax of the two rays
    the point is that keyframe's stereo point, otherwise the rays are triangulated (monocular
    pairs only when their cosine is below ``max_cos_parallax``). Every point must then lie in
    front of both cameras, reproject within the chi-square bounds in both and be at distances
    consistent with the two octaves."""
    checks = checks or TriangulationChecks()
    f1, f2 = view1.features, view2.features
    T_map_cam1, T_map_cam2 = view1.T_map_cam, view2.T_map_cam
    n = len(rows1)
    T_cam1_map, T_cam2_map = invert_pose(T_map_cam1), invert_pose(T_map_cam2)
    xn1, xn2 = _normalised(f1, rows1), _normalised(f2, rows2)
    ray1 = np.column_stack([xn1, np.ones(n)]) @ T_map_cam1[:3, :3].T
    ray2 = np.column_stack([xn2, np.ones(n)]) @ T_map_cam2[:3, :3].T
    cos_rays = np.einsum("ij,ij->i", ray1, ray2) / (
        np.linalg.norm(ray1, axis=1) * np.linalg.norm(ray2, axis=1)
    )
    depth1 = f1.depth_m[rows1].astype(np.float64)
    depth2 = f2.depth_m[rows2].astype(np.float64)
    stereo1, stereo2 = np.isfinite(depth1), np.isfinite(depth2)
    with np.errstate(invalid="ignore"):
        cos_stereo1 = np.where(
            stereo1, np.cos(2.0 * np.arctan2(f1.calibration.baseline_m / 2.0, depth1)), 2.0
        )
        cos_stereo2 = np.where(
            stereo2, np.cos(2.0 * np.arctan2(f2.calibration.baseline_m / 2.0, depth2)), 2.0
        )
    cos_stereo = np.minimum(cos_stereo1, cos_stereo2)
    rays = (
        (cos_rays < cos_stereo)
        & (cos_rays > 0.0)
        & (stereo1 | stereo2 | (cos_rays < checks.max_cos_parallax))
    )
    use1 = ~rays & stereo1 & (cos_stereo1 < cos_stereo2)
    use2 = ~rays & ~use1 & stereo2 & (cos_stereo2 < cos_stereo1)
    xyz = np.full((n, 3), np.nan)
    if rays.any():
        xyz[rays] = triangulate_linear(T_cam1_map, T_cam2_map, xn1[rays], xn2[rays])
    if use1.any():
        cam = camera_points(f1, rows1[use1], depth1[use1])
        xyz[use1] = transform_points(T_map_cam1, cam)
    if use2.any():
        cam = camera_points(f2, rows2[use2], depth2[use2])
        xyz[use2] = transform_points(T_map_cam2, cam)
    ok = (rays | use1 | use2) & np.all(np.isfinite(xyz), axis=1)
    ok &= _reprojection_ok(f1, rows1, T_cam1_map, xyz, checks)
    ok &= _reprojection_ok(f2, rows2, T_cam2_map, xyz, checks)
    ok &= _scale_consistent(view1, rows1, view2, rows2, xyz_map=xyz, checks=checks)
    return Triangulated(xyz_map=xyz, ok=ok, from_stereo=use1 | use2)


def _scale_consistent(
    view1: View,
    rows1: NDArray[np.intp],
    view2: View,
    rows2: NDArray[np.intp],
    *,
    xyz_map: NDArray[np.float64],
    checks: TriangulationChecks,
) -> NDArray[np.bool_]:
    """ORB-SLAM2's scale consistency: ``dist2 / dist1`` within ``scale_ratio_factor`` ×
    scale factor of ``scale1 / scale2`` (the octaves' scales), both distances positive."""
    dist1 = np.linalg.norm(xyz_map - view1.T_map_cam[:3, 3], axis=1)
    dist2 = np.linalg.norm(xyz_map - view2.T_map_cam[:3, 3], axis=1)
    scale = view1.features.scale_factor
    octave1 = view1.features.octaves[rows1].astype(np.float64)
    octave2 = view2.features.octaves[rows2].astype(np.float64)
    ratio_octave = np.power(scale, octave1 - octave2)
    factor = checks.scale_ratio_factor * scale
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio_dist = dist2 / dist1
        ok: NDArray[np.bool_] = (
            (dist1 > 0.0)
            & (dist2 > 0.0)
            & (ratio_dist * factor >= ratio_octave)
            & (ratio_dist <= ratio_octave * factor)
        )
    return ok
