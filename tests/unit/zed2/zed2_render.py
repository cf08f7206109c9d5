"""Render raw (distorted, unrectified) stereo pairs from a known calibration, for tests.

The scene is a textured plane in front of the left camera. Each raw pixel's ray is found with
``cv2.undistortPoints`` and intersected with the plane; the texture is sampled there. The right
camera follows OpenCV's convention ``X_right = R @ X_left + T``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from robotstack.drivers.zed2.modes import Mode
from robotstack.drivers.zed2.rectify import StereoRig

#: A non-trivial ZED2-like calibration per resolution key: distortion, small rotation, offsets.
SAMPLE_INTRINSICS = {
    "2K": (1066.0, 1066.5, 1113.0, 626.0),
    "FHD": (1066.0, 1066.5, 968.0, 545.0),
    "HD": (533.0, 533.25, 644.0, 362.0),
    "VGA": (266.5, 266.6, 338.0, 189.0),
}
SAMPLE_DISTORTION_LEFT = (-0.0421, 0.0113, 0.0006, -0.0004, -0.0049)
SAMPLE_DISTORTION_RIGHT = (-0.0398, 0.0095, -0.0003, 0.0007, -0.0041)
SAMPLE_BASELINE_MM = 119.9
SAMPLE_TY_MM, SAMPLE_TZ_MM = 0.42, -0.61
SAMPLE_ROTATION = {"RX": 0.0042, "CV": -0.0087, "RZ": 0.0023}


def sample_conf_text(
    *, ty_suffix: bool, resolutions: tuple[str, ...] = ("2K", "FHD", "HD", "VGA")
) -> str:
    """A factory calibration file for the sample calibration, TY/TZ with or without suffix."""
    lines: list[str] = []
    for side, shift, disto in (
        ("LEFT", 0.0, SAMPLE_DISTORTION_LEFT),
        ("RIGHT", 1.5, SAMPLE_DISTORTION_RIGHT),
    ):
        for res in resolutions:
            fx, fy, cx, cy = SAMPLE_INTRINSICS[res]
            scale = fx / 1066.0
            lines += [
                f"[{side}_CAM_{res}]",
                f"fx={fx + shift * scale}",
                f"fy={fy + shift * scale}",
                f"cx={cx - 2 * shift * scale}",
                f"cy={cy + shift * scale}",
                *(f"{k}={v}" for k, v in zip(("k1", "k2", "p1", "p2", "k3"), disto, strict=True)),
                "",
            ]
    lines += ["[STEREO]", f"Baseline={SAMPLE_BASELINE_MM}"]
    for res in resolutions:
        if ty_suffix:
            lines += [f"TY_{res}={SAMPLE_TY_MM}", f"TZ_{res}={SAMPLE_TZ_MM}"]
        lines += [f"{axis}_{res}={value}" for axis, value in SAMPLE_ROTATION.items()]
    if not ty_suffix:
        lines += [f"TY={SAMPLE_TY_MM}", f"TZ={SAMPLE_TZ_MM}"]
    lines += ["", "[MISC]", "Sensor_ID=1", ""]
    return "\n".join(lines)


@dataclass(frozen=True)
class Plane:
    """A plane ``normal . X = distance_m`` in left-camera coordinates, textured with ``texture``
    at ``texel_m`` metres per texel."""

    normal: NDArray[np.float64]
    distance_m: float
    texture: NDArray[np.uint8]
    texel_m: float


def make_plane(seed: int = 0, *, distance_m: float = 2.5) -> Plane:
    """A slightly tilted plane with a blurred random texture (good for corner features)."""
    rng = np.random.default_rng(seed)
    noise = rng.integers(0, 256, (512, 512), dtype=np.uint8)
    texture = cv2.resize(noise, (2048, 2048), interpolation=cv2.INTER_CUBIC)
    texture = cv2.GaussianBlur(texture, (0, 0), 1.2)
    normal = np.array([0.15, -0.1, 1.0])
    return Plane(normal / np.linalg.norm(normal), distance_m, texture, 0.005)


def _render_eye(
    K: NDArray[np.float64],
    D: NDArray[np.float64],
    *,
    center: NDArray[np.float64],
    to_left: NDArray[np.float64],
    size: tuple[int, int],
    plane: Plane,
) -> NDArray[np.uint8]:
    width, height = size
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    pixels = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    normalized = cv2.undistortPoints(pixels, K, D).reshape(-1, 2)
    rays = np.hstack([normalized, np.ones((len(normalized), 1))]) @ to_left.T
    t = (plane.distance_m - plane.normal @ center) / (rays @ plane.normal)
    points = center + rays * t[:, None]
    e1 = np.cross([0.0, 1.0, 0.0], plane.normal)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(plane.normal, e1)
    half = plane.texture.shape[0] / 2
    map_x = (points @ e1 / plane.texel_m + half).reshape(height, width).astype(np.float32)
    map_y = (points @ e2 / plane.texel_m + half).reshape(height, width).astype(np.float32)
    return np.asarray(cv2.remap(plane.texture, map_x, map_y, cv2.INTER_CUBIC), dtype=np.uint8)


def render_pair(rig: StereoRig, plane: Plane) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
    """Raw left and right images of ``plane`` seen by ``rig``."""
    left = _render_eye(
        rig.K_left, rig.D_left, center=np.zeros(3), to_left=np.eye(3), size=rig.eye_size,
        plane=plane,
    )  # fmt: skip
    right = _render_eye(
        rig.K_right, rig.D_right, center=-rig.R.T @ rig.T_m, to_left=rig.R.T,
        size=rig.eye_size, plane=plane,
    )  # fmt: skip
    return left, right


def side_by_side(
    mode: Mode, left: NDArray[np.uint8], right: NDArray[np.uint8]
) -> NDArray[np.uint8]:
    """The camera's side-by-side frame of two eye images."""
    assert left.shape == right.shape == (mode.height, mode.eye_width)
    return np.hstack([left, right])


def gray_to_yuyv(gray: NDArray[np.uint8], rng: np.random.Generator) -> NDArray[np.uint8]:
    """A YUYV (H, W, 2) buffer whose Y samples are ``gray`` and chroma is random."""
    chroma = rng.integers(0, 256, gray.shape, dtype=np.uint8)
    return np.stack([gray, chroma], axis=2)
