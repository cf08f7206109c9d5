"""A synthetic stereo world for localizer and map-file tests (independent of the image front end):
known 3D points with random ORB-like descriptors, seen by a stereo camera on a known planar path,
turned into StereoFeatures, and maps built from such views at known poses."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from robotstack.localizers.visual.model import StereoFeatures, VisualMap, default_camera_mount
from robotstack.localizers.visual.posed_map import map_from_posed_frames
from robotstack.stereo import StereoCalibration

CALIB = StereoCalibration(672, 376, 340.0, 340.0, 336.0, 188.0, 0.12)
MOUNT = default_camera_mount(1.0)
SCALE = 1.2


def world_points(seed: int, n: int = 6000) -> tuple[NDArray[np.float64], NDArray[np.uint8]]:
    """Points on the walls of a 60 m x 6 m corridor (x along it, z up) and their descriptors."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-5.0, 55.0, n)
    side = rng.choice([-3.0, 3.0], n)
    y = side + rng.normal(0.0, 0.05, n)
    z = rng.uniform(0.0, 2.5, n)
    return np.column_stack([x, y, z]), rng.integers(0, 256, (n, 32), dtype=np.uint8)


def base_pose(x: float, y: float = 0.0, yaw: float = 0.0) -> NDArray[np.float64]:
    """``T_world_base`` of a planar pose."""
    pose = np.eye(4)
    pose[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    pose[:3, 3] = [x, y, 0.0]
    return pose


def observe(
    xyz: NDArray[np.float64],
    desc: NDArray[np.uint8],
    T_world_cam: NDArray[np.float64],
    *,
    seed: int,
    stamp_ns: int = 0,
    pixel_noise: float = 0.3,
    bit_flips: int = 3,
    max_depth_m: float = 4.8,
    max_features: int = 1000,
) -> StereoFeatures:
    """The features a camera at ``T_world_cam`` would extract (noise on pixels and bits)."""
    rng = np.random.default_rng(seed)
    T_cam_world = np.linalg.inv(T_world_cam)
    pc = xyz @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = CALIB.fx * pc[:, 0] / z + CALIB.cx
        v = CALIB.fy * pc[:, 1] / z + CALIB.cy
    seen = np.flatnonzero(
        (z > 0.3) & (z < 12.0) & (u >= 0) & (u < CALIB.width) & (v >= 0) & (v < CALIB.height)
    )
    if len(seen) > max_features:
        seen = np.sort(rng.choice(seen, max_features, replace=False))
    n = len(seen)
    octave = np.clip(np.floor(np.log(6.0 / z[seen]) / np.log(SCALE) + 3), 0, 7).astype(np.int8)
    noise = rng.normal(0.0, pixel_noise, (n, 2)) * SCALE ** octave[:, None]
    px = np.column_stack([u[seen], v[seen]]) + noise
    d = desc[seen].copy()
    for _ in range(bit_flips):
        byte = rng.integers(0, 32, n)
        d[np.arange(n), byte] ^= (1 << rng.integers(0, 8, n)).astype(np.uint8)
    depth = z[seen] * (1.0 + rng.normal(0.0, 0.005, n))
    right = px[:, 0] - CALIB.fx * CALIB.baseline_m / depth
    depth_f = depth.astype(np.float32)
    depth_f[depth > max_depth_m] = np.nan
    return StereoFeatures(
        stamp_ns=stamp_ns,
        sequence=0,
        calibration=CALIB,
        keypoints_px=px.astype(np.float32),
        octaves=octave,
        descriptors=d,
        right_x_px=right.astype(np.float32),
        depth_m=depth_f,
        scale_factor=SCALE,
    )


def corridor_map(
    seed: int = 1, *, start_m: float = 0.0, end_m: float = 40.0, step_m: float = 1.0
) -> tuple[VisualMap, NDArray[np.float64], NDArray[np.uint8]]:
    """A map of keyframes every ``step_m`` along the corridor (map frame = world frame)."""
    xyz, desc = world_points(seed)
    xs = np.arange(start_m, end_m + 1e-9, step_m)
    poses = [base_pose(float(x)) @ MOUNT for x in xs]
    features = [
        observe(xyz, desc, pose, seed=100 + i, stamp_ns=i * 1_000_000_000)
        for i, pose in enumerate(poses)
    ]
    return map_from_posed_frames(features, poses, T_base_cam=MOUNT, condition="c1"), xyz, desc
