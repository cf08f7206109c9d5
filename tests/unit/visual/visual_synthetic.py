"""Synthetic stereo scenes for mapper tests: known 3D points with random ORB-like descriptors,
seen by a known stereo camera along a known planar trajectory, turned into StereoFeatures
(independent of the image front end)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from robotstack.localizers.visual.geometry3d import invert_pose, transform_points, yaw_pose
from robotstack.localizers.visual.model import StereoFeatures, default_camera_mount
from robotstack.stereo import StereoCalibration

CALIB = StereoCalibration(672, 376, 340.0, 340.0, 336.0, 188.0, 0.12)
SCALE = 1.2
N_LEVELS = 8


@dataclass
class Scene:
    """World points (N, 3), their descriptors (N, 32), octave-0 distances (N,) and detector
    strengths (N,): a frame keeps its strongest visible points, as a feature detector would."""

    xyz: NDArray[np.float64]
    desc: NDArray[np.uint8]
    ref_dist: NDArray[np.float64]
    strength: NDArray[np.float64]


def make_scene(rng: np.random.Generator, n_points: int = 8000) -> Scene:
    """Points filling a 40 m x 8 m x 3 m hall (world frame, z up)."""
    xyz = np.column_stack(
        [rng.uniform(-8, 32, n_points), rng.uniform(-4, 4, n_points), rng.uniform(0, 3, n_points)]
    )
    desc = rng.integers(0, 256, (n_points, 32), dtype=np.uint8)
    return Scene(xyz, desc, rng.uniform(4.0, 9.0, n_points), rng.random(n_points))


def arc_trajectory(
    n_frames: int, step_m: float, turn_rad_per_m: float
) -> list[NDArray[np.float64]]:
    """World ``T_world_base`` poses along an arc starting at the origin heading +x."""
    poses, x, y, yaw = [], 0.0, 0.0, 0.0
    for _ in range(n_frames):
        poses.append(yaw_pose(x, y, yaw))
        x += step_m * np.cos(yaw)
        y += step_m * np.sin(yaw)
        yaw += turn_rad_per_m * step_m
    return poses


def observe(
    scene: Scene,
    T_world_cam: NDArray[np.float64],
    rng: np.random.Generator,
    *,
    stamp_ns: int,
    sequence: int,
    pixel_noise: float = 0.3,
    max_depth_m: float = 4.8,
    max_features: int = 800,
    bit_flips: int = 4,
) -> StereoFeatures:
    """StereoFeatures of the scene seen from a camera pose (noisy pixels, flipped bits)."""
    cam = transform_points(invert_pose(T_world_cam), scene.xyz)
    z = cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = CALIB.fx * cam[:, 0] / z + CALIB.cx
        v = CALIB.fy * cam[:, 1] / z + CALIB.cy
    ok = (z > 0.3) & (u >= 0) & (u < CALIB.width) & (v >= 0) & (v < CALIB.height) & (z < 15.0)
    idx = np.flatnonzero(ok)
    idx = idx[np.argsort(-scene.strength[idx])][:max_features]
    dist = np.linalg.norm(cam[idx], axis=1)
    octave = np.clip(np.round(np.log(scene.ref_dist[idx] / dist) / np.log(SCALE)), 0, N_LEVELS - 1)
    sigma = pixel_noise * SCALE**octave
    px = np.column_stack([u[idx], v[idx]]) + rng.normal(0, 1, (len(idx), 2)) * sigma[:, None]
    right = u[idx] - CALIB.fx * CALIB.baseline_m / z[idx] + rng.normal(0, 1, len(idx)) * sigma
    depth = CALIB.fx * CALIB.baseline_m / (px[:, 0] - right)
    depth[~(depth < max_depth_m)] = np.nan
    right[z[idx] > 3 * max_depth_m] = np.nan
    desc = scene.desc[idx].copy()
    for _ in range(bit_flips):
        byte = rng.integers(0, 32, len(idx))
        bit = rng.integers(0, 8, len(idx)).astype(np.uint8)
        desc[np.arange(len(idx)), byte] ^= (1 << bit).astype(np.uint8)
    return StereoFeatures(
        stamp_ns=stamp_ns,
        sequence=sequence,
        calibration=CALIB,
        keypoints_px=px.astype(np.float32),
        octaves=octave.astype(np.int8),
        descriptors=desc,
        right_x_px=right.astype(np.float32),
        depth_m=depth.astype(np.float32),
        scale_factor=SCALE,
    )


def sequence(
    scene: Scene,
    base_poses: list[NDArray[np.float64]],
    rng: np.random.Generator,
    *,
    camera_height_m: float = 1.0,
    period_ns: int = 66_666_667,
) -> tuple[list[StereoFeatures], NDArray[np.float64]]:
    """Features of every pose and the camera mount used."""
    mount = default_camera_mount(camera_height_m)
    frames = [
        observe(scene, T @ mount, rng, stamp_ns=i * period_ns, sequence=i)
        for i, T in enumerate(base_poses)
    ]
    return frames, mount
