"""Build a :class:`VisualMap` from stereo features whose camera poses are already known.

For maps from ground truth (tests, benchmarks, datasets with survey poses) and as a reference
for the mapper: every frame becomes a keyframe; its stereo keypoints (those with depth) become
map points unless they match, by projection with the known pose, a point of the recent keyframes,
in which case they add an observation to it; keypoints without depth that match a point add an
observation too. Points then get ORB-SLAM2's attributes: the most central descriptor of their
observations, the mean viewing direction and the scale-invariance distance range of their first
observation. Covisibility counts the points two keyframes share.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from robotstack.errors import InputError
from robotstack.localizers.visual.frontend import hamming_rows
from robotstack.localizers.visual.geometry3d import invert_pose
from robotstack.localizers.visual.matching import match_by_projection, project
from robotstack.localizers.visual.model import StereoFeatures, VisualMap, camera_points

#: Keyframes share an edge when they see at least this many points (ORB-SLAM2: 15).
COVISIBILITY_MIN_SHARED = 15


def backproject(features: StereoFeatures) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """Keypoints with stereo depth and their 3D positions in the camera optical frame (m)."""
    rows = np.flatnonzero(np.isfinite(features.depth_m))
    return rows, camera_points(features, rows, features.depth_m[rows])


def covisibility_edges(
    kf_offsets: NDArray[np.int64], kp_point: NDArray[np.int32], n_points: int
) -> NDArray[np.int32]:
    """``(kf_i, kf_j, shared)`` rows, ``kf_i < kf_j``, for pairs sharing at least
    :data:`COVISIBILITY_MIN_SHARED` points; a keyframe with no such pair keeps its best one."""
    n_kf = len(kf_offsets) - 1
    kf_of_kp = np.repeat(np.arange(n_kf), np.diff(kf_offsets))
    seen = kp_point >= 0
    incidence = np.zeros((n_kf, n_points), dtype=np.float32)
    incidence[kf_of_kp[seen], kp_point[seen]] = 1.0
    shared = (incidence @ incidence.T).astype(np.int64)
    np.fill_diagonal(shared, 0)
    keep = shared >= COVISIBILITY_MIN_SHARED
    for k in range(n_kf):
        if not keep[k].any() and shared[k].max(initial=0) > 0:
            best = int(np.argmax(shared[k]))
            keep[k, best] = keep[best, k] = True
    rows, cols = np.nonzero(np.triu(keep, 1))
    return np.stack([rows, cols, shared[rows, cols]], axis=1).astype(np.int32).reshape(-1, 3)


def map_from_posed_frames(
    features: Sequence[StereoFeatures],
    T_map_cam: Sequence[NDArray[np.float64]],
    *,
    T_base_cam: NDArray[np.float64],
    condition: str = "",
    n_levels: int = 8,
    search_keyframes: int = 5,
    radius_px: float = 3.0,
) -> VisualMap:
    """A map with one keyframe per frame at the given camera poses (``T_map_cam``, 4x4 each).

    ``T_base_cam`` is the camera mount stored in the map (the reference line is the base_link
    path); ``search_keyframes`` recent keyframes are searched for points a frame re-observes, in a
    ``radius_px`` × octave-scale window around their projection.
    """
    if len(features) != len(T_map_cam) or not features:
        raise InputError(
            f"need as many poses as frames (and at least one): {len(features)} frames, "
            f"{len(T_map_cam)} poses",
            field="T_map_cam",
        )
    scale_factor = features[0].scale_factor
    calib = features[0].calibration
    pt_xyz: list[NDArray[np.float64]] = []
    point_desc_first: list[NDArray[np.uint8]] = []
    n_points = 0
    kp_point_all: list[NDArray[np.int32]] = []
    kf_points: list[NDArray[np.int32]] = []
    for k, (feat, pose) in enumerate(zip(features, T_map_cam, strict=True)):
        if feat.calibration != calib or feat.scale_factor != scale_factor:
            raise InputError(
                "all frames must share one calibration and pyramid", field=f"frame {k}"
            )
        kp_point = np.full(len(feat), -1, dtype=np.int32)
        recent = [p for p in kf_points[-search_keyframes:] if len(p)]
        if recent and n_points:
            candidates = np.unique(np.concatenate(recent))
            xyz = np.concatenate(pt_xyz)[candidates]
            T_cam_map = invert_pose(np.asarray(pose, dtype=np.float64))
            proj = project(T_cam_map, xyz, calib)
            front = proj.depth_m > 0.1
            matches = match_by_projection(
                feat,
                feat.grid,
                proj.uv_px[front],
                np.concatenate(point_desc_first)[candidates[front]],
                radius_px=radius_px * scale_factor**2,
                max_hamming=64,
                right_u_px=proj.right_u_px[front],
            )
            kp_point[matches.keypoints] = candidates[front][matches.rows]
        rows, xyz_cam = backproject(feat)
        new = rows[kp_point[rows] < 0]
        new_xyz = xyz_cam[kp_point[rows] < 0] @ pose[:3, :3].T + pose[:3, 3]
        kp_point[new] = np.arange(n_points, n_points + len(new), dtype=np.int32)
        n_points += len(new)
        pt_xyz.append(new_xyz)
        point_desc_first.append(feat.descriptors[new])
        kp_point_all.append(kp_point)
        kf_points.append(kp_point[kp_point >= 0])
    kf_offsets = np.r_[0, np.cumsum([len(f) for f in features])].astype(np.int64)
    kp_point = np.concatenate(kp_point_all)
    kp_desc = np.concatenate([f.descriptors for f in features])
    kp_px = np.concatenate([f.keypoints_px for f in features]).astype(np.float32)
    kp_octave = np.concatenate([f.octaves for f in features]).astype(np.int8)
    kp_depth = np.concatenate([f.depth_m for f in features]).astype(np.float32)
    poses = np.stack([np.asarray(p, dtype=np.float64) for p in T_map_cam])
    xyz_all = np.concatenate(pt_xyz) if pt_xyz else np.zeros((0, 3))
    attrs = _point_attributes(
        xyz_all,
        kf_offsets=kf_offsets,
        kp_point=kp_point,
        kp_desc=kp_desc,
        kp_octave=kp_octave,
        poses=poses,
        scale_factor=scale_factor,
        n_levels=n_levels,
    )
    base = poses @ invert_pose(np.asarray(T_base_cam, dtype=np.float64))
    return VisualMap(
        kf_stamps_ns=np.array([f.stamp_ns for f in features], dtype=np.int64),
        kf_T_map_cam=poses,
        kf_offsets=kf_offsets,
        kp_px=kp_px,
        kp_octave=kp_octave,
        kp_depth_m=kp_depth,
        kp_desc=kp_desc,
        kp_point=kp_point,
        pt_xyz=xyz_all,
        pt_desc=attrs[0],
        pt_normal=attrs[1],
        pt_min_dist_m=attrs[2],
        pt_max_dist_m=attrs[3],
        pt_n_obs=attrs[4],
        covisibility=covisibility_edges(kf_offsets, kp_point, len(xyz_all)),
        reference_line=base[:, :3, 3].copy(),
        calibration=calib,
        T_base_cam=np.asarray(T_base_cam, dtype=np.float64),
        scale_factor=scale_factor,
        condition=condition,
        T_align=np.eye(4),
    )


def _point_attributes(
    xyz: NDArray[np.float64],
    *,
    kf_offsets: NDArray[np.int64],
    kp_point: NDArray[np.int32],
    kp_desc: NDArray[np.uint8],
    kp_octave: NDArray[np.int8],
    poses: NDArray[np.float64],
    scale_factor: float,
    n_levels: int,
) -> tuple[
    NDArray[np.uint8],
    NDArray[np.float32],
    NDArray[np.float32],
    NDArray[np.float32],
    NDArray[np.int32],
]:
    """Descriptor, normal, distance range and observation count of every point."""
    n = len(xyz)
    kf_of_kp = np.repeat(np.arange(len(poses)), np.diff(kf_offsets))
    obs = np.flatnonzero(kp_point >= 0)
    obs = obs[np.argsort(kp_point[obs], kind="stable")]
    point = kp_point[obs]
    centres = poses[kf_of_kp[obs], :3, 3]
    rays = xyz[point] - centres
    dist = np.linalg.norm(rays, axis=1)
    normal_sum = np.zeros((n, 3))
    np.add.at(normal_sum, point, rays / dist[:, None])
    norms = np.linalg.norm(normal_sum, axis=1, keepdims=True)
    normals = (normal_sum / np.where(norms > 0, norms, 1.0)).astype(np.float32)
    n_obs = np.bincount(point, minlength=n).astype(np.int32)
    first = np.searchsorted(point, np.arange(n))
    max_dist = (dist[first] * scale_factor ** kp_octave[obs[first]].astype(np.float64)).astype(
        np.float32
    )
    min_dist = (max_dist / scale_factor ** (n_levels - 1)).astype(np.float32)
    desc = kp_desc[obs[first]].copy()
    multi = np.flatnonzero(n_obs > 2)
    for p in multi:
        rows = obs[first[p] : first[p] + n_obs[p]]
        d = kp_desc[rows]
        pair = np.array([hamming_rows(d, np.broadcast_to(x, d.shape)) for x in d])
        desc[p] = d[int(np.argmin(np.median(pair, axis=1)))]
    return desc, normals, min_dist, max_dist, n_obs
