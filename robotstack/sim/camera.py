"""The simulated ZED2-like stereo camera: intrinsics per resolution and the mount on the chair.

Geometry follows a ZED2 (baseline 0.12 m, rectified pinhole pair, the left eye is the reference).
Focal lengths are typical of ZED2 factory calibrations (~350 px at VGA, ~700 px at HD720).
The mount ``T_base_cam`` (4x4) maps points of the left camera's optical frame (z forward, x right,
y down) into base_link (x forward, y left, z up), REP-103.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from robotstack.errors import InputError
from robotstack.ranges import FINITE, check_value
from robotstack.stereo import StereoCalibration

ZED2_BASELINE_M = 0.12

#: Resolution name -> (width, height, focal length px) of one rectified eye.
RESOLUTIONS: dict[str, tuple[int, int, float]] = {
    "VGA": (672, 376, 350.0),
    "HD720": (1280, 720, 700.0),
    "HD1080": (1920, 1080, 1050.0),
}

#: Optical axes in base_link axes: camera z -> base x, camera x -> base -y, camera y -> base -z.
R_BASE_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

DEFAULT_CAMERA_HEIGHT_M = 1.0
DEFAULT_CAMERA_FORWARD_M = 0.0


def calibration_for(resolution: str, *, baseline_m: float = ZED2_BASELINE_M) -> StereoCalibration:
    """Rectified intrinsics of the simulated camera at ``resolution`` (``VGA``, ``HD720``,
    ``HD1080``); the principal point is the image centre."""
    key = resolution.upper()
    if key not in RESOLUTIONS:
        raise InputError(
            f"unknown resolution {resolution!r} (known: {', '.join(RESOLUTIONS)})",
            field="resolution",
        )
    width, height, focal = RESOLUTIONS[key]
    return StereoCalibration(
        width=width,
        height=height,
        fx=focal,
        fy=focal,
        cx=(width - 1) / 2.0,
        cy=(height - 1) / 2.0,
        baseline_m=baseline_m,
    )


def camera_mount(
    *,
    height_m: float = DEFAULT_CAMERA_HEIGHT_M,
    forward_m: float = DEFAULT_CAMERA_FORWARD_M,
    left_m: float = 0.0,
    pitch_down_rad: float = 0.0,
    yaw_rad: float = 0.0,
) -> NDArray[np.float64]:
    """``T_base_cam`` of the left eye: position (m) in base_link, looking forward, turned by
    ``yaw_rad`` (left positive) and tilted down by ``pitch_down_rad``."""
    for name, value in (("height_m", height_m), ("pitch_down_rad", pitch_down_rad)):
        check_value(value, FINITE, name, error=InputError)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    cp, sp = math.cos(pitch_down_rad), math.sin(pitch_down_rad)
    yaw = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    pitch = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])  # about base y: x dips
    mount = np.eye(4)
    mount[:3, :3] = yaw @ pitch @ R_BASE_OPTICAL
    mount[:3, 3] = (forward_m, left_m, height_m)
    return mount


def base_to_world(x: float, y: float, yaw: float) -> NDArray[np.float64]:
    """4x4 ``T_world_base`` of a planar base pose (m, rad)."""
    c, s = math.cos(yaw), math.sin(yaw)
    transform = np.eye(4)
    transform[:2, :2] = ((c, -s), (s, c))
    transform[:2, 3] = (x, y)
    return transform
