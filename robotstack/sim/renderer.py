"""Stereo renderer: exact images of the world's planar surfaces from any camera pose.

Each surface is cut into tiles (at most ``world.tile_size_m(surface)`` on a side). Per eye,
tiles facing away, outside the view or of a surface that is not there under the condition
(movable furniture standing elsewhere) are culled in one vectorised step; each remaining tile is
clipped against the near plane, projected, and its texture warped into the tile's screen
bounding box with the plane's exact homography (``cv2.warpPerspective``, bilinear, from the mip
level that matches the tile's screen scale). Occlusion uses a depth buffer of inverse depth,
which is affine in pixel coordinates on a plane, so it costs one broadcast add per tile. A tile
covers exactly the pixels whose centres fall inside its projected outline: per image row the
outline's span is found from its edges, so surface edges (and occlusion boundaries) are placed
to the pixel centre. The result is a pinhole image without lens distortion: the simulated frames
are already rectified. Sensor noise and vignetting are added per frame, seeded by (seed, frame
sequence, eye), so a run is reproducible.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from robotstack.geometry import Pose2D
from robotstack.sim.appearance import Appearance, appearance_of
from robotstack.sim.camera import base_to_world, calibration_for, camera_mount
from robotstack.sim.conditions import Condition
from robotstack.sim.world import Surface, World
from robotstack.stereo import StereoCalibration, StereoFrame

NEAR_M = 0.05
#: Pixel centres this close (px) outside a tile's outline still count as inside, so that tiles
#: meeting at an edge or a corner never leave a crack between them.
EDGE_TOLERANCE_PX = 0.01


@dataclass(frozen=True)
class EyeImage:
    """One rendered eye before sensor effects: grey image (H, W) uint8 and inverse depth (H, W)
    float32 (1/m along the optical axis; 0 where nothing was hit)."""

    image: NDArray[np.uint8]
    inverse_depth: NDArray[np.float32]

    def depth_m(self) -> NDArray[np.float32]:
        """Depth along the optical axis (m); ``inf`` where nothing was hit."""
        with np.errstate(divide="ignore"):
            return np.where(self.inverse_depth > 0, 1.0 / self.inverse_depth, np.inf).astype(
                np.float32
            )


@dataclass(frozen=True)
class StereoView:
    """A rendered stereo pair with its ground truth: the base pose (world frame), the left eye's
    ``T_world_cam`` and the noise-free eyes with depth."""

    pose: Pose2D
    T_world_cam: NDArray[np.float64]
    left: NDArray[np.uint8]
    right: NDArray[np.uint8]
    clean_left: EyeImage
    clean_right: EyeImage


class StereoRenderer:
    """Renders the world as seen by a ZED2-like stereo pair mounted on the chair.

    ``calibration`` defaults to :func:`calibration_for` ``(resolution)``; ``mount`` is
    ``T_base_cam`` (4x4, left eye), default :func:`camera_mount`; ``seed`` seeds the sensor noise.
    """

    def __init__(
        self,
        world: World,
        *,
        resolution: str = "VGA",
        calibration: StereoCalibration | None = None,
        mount: NDArray[np.float64] | None = None,
        seed: int = 0,
    ) -> None:
        self.world = world
        self.calibration = calibration or calibration_for(resolution)
        self.T_base_cam = camera_mount() if mount is None else np.asarray(mount, np.float64)
        if self.T_base_cam.shape != (4, 4):
            raise ValueError(f"mount must be a 4x4 transform, got {self.T_base_cam.shape}")
        self.seed = seed
        cal = self.calibration
        self._K = cal.K
        self._u = np.arange(cal.width, dtype=np.float32)[None, :]
        self._v = np.arange(cal.height, dtype=np.float32)[:, None]
        radius2 = ((self._u - cal.cx) / cal.cx) ** 2 + ((self._v - cal.cy) / cal.cy) ** 2
        self._radius2 = (radius2 / 2.0).astype(np.float32)
        self._vignette: dict[float, NDArray[np.float32]] = {}
        self._noise: NDArray[np.float32] | None = None
        self._build_tiles()

    def _build_tiles(self) -> None:
        corners, owners, extents = [], [], []
        for index, surface in enumerate(self.world.surfaces):
            tile = self.world.tile_size_m(surface)
            nu = max(1, math.ceil(surface.width_m / tile - 1e-9))
            nv = max(1, math.ceil(surface.height_m / tile - 1e-9))
            for i in range(nu):
                for j in range(nv):
                    s0, s1 = surface.width_m * i / nu, surface.width_m * (i + 1) / nu
                    t0, t1 = surface.height_m * j / nv, surface.height_m * (j + 1) / nv
                    o, u, v = surface.origin, surface.u, surface.v
                    corners.append(
                        [
                            o + s0 * u + t0 * v,
                            o + s1 * u + t0 * v,
                            o + s1 * u + t1 * v,
                            o + s0 * u + t1 * v,
                        ]
                    )
                    owners.append(index)
                    extents.append(max(s1 - s0, t1 - t0))
        self._tile_corners = np.array(corners, dtype=np.float64)
        self._tile_owner = np.array(owners, dtype=np.int64)
        self._normals = np.array([s.normal for s in self.world.surfaces])
        self._origins = np.array([s.origin for s in self.world.surfaces])

    # -- poses ------------------------------------------------------------------------------

    def camera_pose(self, pose: Pose2D) -> NDArray[np.float64]:
        """``T_world_cam`` (4x4) of the left eye when the base is at ``pose`` (world frame)."""
        return base_to_world(pose.x, pose.y, pose.yaw) @ self.T_base_cam

    def right_eye_pose(self, T_world_cam: NDArray[np.float64]) -> NDArray[np.float64]:
        """``T_world_cam`` of the right eye: the baseline along the left eye's +x."""
        offset = np.eye(4)
        offset[0, 3] = self.calibration.baseline_m
        return T_world_cam @ offset

    # -- rendering --------------------------------------------------------------------------

    def render_eye(self, appearance: Appearance, T_world_cam: NDArray[np.float64]) -> EyeImage:
        """The noise-free image and inverse depth seen by a camera at ``T_world_cam``."""
        cal = self.calibration
        width, height = cal.width, cal.height
        image = np.zeros((height, width), np.uint8)
        zbuf = np.zeros((height, width), np.float32)
        R_cw = T_world_cam[:3, :3].T
        centre = T_world_cam[:3, 3]
        offsets = np.einsum("ij,ij->i", self._normals, self._origins - centre)  # < 0: facing
        present = np.array([bool(a.levels) for a in appearance.surfaces])
        tiles = np.nonzero((offsets[self._tile_owner] < -1e-9) & present[self._tile_owner])[0]
        cam = (self._tile_corners[tiles] - centre) @ R_cw.T  # (T, 4, 3)
        x, y, z = cam[:, :, 0], cam[:, :, 1], cam[:, :, 2]
        # Frustum culling: drop a tile when all its corners lie outside one bounding plane.
        outside = (
            (z < NEAR_M).all(axis=1)
            | (cal.fx * x + (cal.cx + 0.5) * z < 0).all(axis=1)
            | (cal.fx * x - (width - 0.5 - cal.cx) * z > 0).all(axis=1)
            | (cal.fy * y + (cal.cy + 0.5) * z < 0).all(axis=1)
            | (cal.fy * y - (height - 0.5 - cal.cy) * z > 0).all(axis=1)
        )
        keep = np.nonzero(~outside)[0]
        if len(keep) == 0:
            return EyeImage(image, zbuf)
        # Inverse depth on each surface's plane is a*u + b*v + c (pixel coordinates).
        n_c = self._normals @ R_cw.T
        inv_d = 1.0 / np.where(offsets < -1e-9, offsets, -1.0)
        coeff_a = n_c[:, 0] / cal.fx * inv_d
        coeff_b = n_c[:, 1] / cal.fy * inv_d
        coeff_c = (n_c[:, 2] - n_c[:, 0] * cal.cx / cal.fx - n_c[:, 1] * cal.cy / cal.fy) * inv_d
        homographies: dict[tuple[int, int], NDArray[np.float64]] = {}
        for k in keep:
            tile = int(tiles[k])
            polygon = cam[k] if (z[k] >= NEAR_M).all() else _clip_near(cam[k])
            if len(polygon) < 3:
                continue
            pz = polygon[:, 2]
            px = cal.fx * polygon[:, 0] / pz + cal.cx
            py = cal.fy * polygon[:, 1] / pz + cal.cy
            x0 = max(0, math.floor(px.min()))
            y0 = max(0, math.floor(py.min()))
            x1 = min(width, math.ceil(px.max()) + 1)
            y1 = min(height, math.ceil(py.max()) + 1)
            if x1 <= x0 or y1 <= y0:
                continue
            owner = int(self._tile_owner[tile])
            surface = self.world.surfaces[owner]
            levels = appearance.surfaces[owner].levels
            texels_per_px = surface.px_per_m * float(pz.sum()) / (len(pz) * cal.fx)
            level = (
                0 if texels_per_px < 2.0 else min(len(levels) - 1, int(math.log2(texels_per_px)))
            )
            H = homographies.get((owner, level))
            if H is None:
                H = self._homography(surface, levels[level].shape, R_cw, centre)
                homographies[(owner, level)] = H
            bw, bh = x1 - x0, y1 - y0
            shifted = H.copy()
            shifted[0] -= x0 * H[2]
            shifted[1] -= y0 * H[2]
            warped = cv2.warpPerspective(
                levels[level],
                shifted,
                (bw, bh),
                flags=cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_REPLICATE,
            )
            inverse = np.float32(coeff_a[owner]) * self._u[:, x0:x1] + (
                np.float32(coeff_b[owner]) * self._v[y0:y1] + np.float32(coeff_c[owner])
            )
            zview = zbuf[y0:y1, x0:x1]
            lo, hi = _row_spans(px, py, y0, y1)
            columns = self._u[:, x0:x1]
            take = np.greater(inverse, zview)
            take &= columns >= lo
            take &= columns <= hi
            np.copyto(zview, inverse, where=take)
            np.copyto(image[y0:y1, x0:x1], warped, where=take)
        return EyeImage(image, zbuf)

    def _homography(
        self,
        surface: Surface,
        shape: tuple[int, ...],
        R_cw: NDArray[np.float64],
        centre: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """Texel (x, y) of a framed texture level of ``shape`` (one texel of frame on each side)
        on ``surface`` -> image pixel (homogeneous)."""
        sx = (shape[1] - 2) / surface.width_m
        sy = (shape[0] - 2) / surface.height_m
        cu, cv_ = R_cw @ surface.u / sx, R_cw @ surface.v / sy
        # Texel centre (x, y) lies at surface coordinates ((x - 1 + 0.5) / sx, (y - 1 + 0.5) / sy).
        t = R_cw @ (surface.origin - centre) - 0.5 * (cu + cv_)
        return np.asarray(self._K @ np.column_stack([cu, cv_, t]), dtype=np.float64)

    def sensor(
        self, eye: EyeImage, condition: Condition, *, sequence: int, eye_index: int
    ) -> NDArray[np.uint8]:
        """Vignetting and Gaussian noise of ``condition`` applied to a clean eye image.

        The noise of frame ``sequence`` is a window, at an offset drawn from
        (seed, sequence, eye), into a fixed field of unit Gaussian noise twice the image size:
        independent enough between frames and eyes, and much cheaper than fresh draws."""
        vignette = self._vignette.get(condition.vignetting)
        if vignette is None:
            vignette = (1.0 - condition.vignetting * self._radius2).astype(np.float32)
            self._vignette[condition.vignetting] = vignette
        shaded = cv2.multiply(eye.image, vignette, dtype=cv2.CV_32F)
        if condition.noise_sigma <= 0:
            return np.asarray(cv2.convertScaleAbs(shaded))
        height, width = eye.image.shape
        if self._noise is None:
            field = np.random.default_rng([self.seed, 0x5EED])
            self._noise = field.standard_normal((2 * height, 2 * width), dtype=np.float32)
        pick = np.random.default_rng([self.seed, sequence, eye_index])
        oy, ox = int(pick.integers(height)), int(pick.integers(width))
        noise = self._noise[oy : oy + height, ox : ox + width]
        return np.asarray(
            cv2.addWeighted(shaded, 1.0, noise, condition.noise_sigma, 0.0, dtype=cv2.CV_8U)
        )

    def render_view(self, pose: Pose2D, condition: Condition, *, sequence: int = 0) -> StereoView:
        """Both eyes at base pose ``pose`` under ``condition``, with ground truth."""
        appearance = appearance_of(self.world, condition)
        T_left = self.camera_pose(pose)
        left = self.render_eye(appearance, T_left)
        right = self.render_eye(appearance, self.right_eye_pose(T_left))
        return StereoView(
            pose,
            T_left,
            self.sensor(left, condition, sequence=sequence, eye_index=0),
            self.sensor(right, condition, sequence=sequence, eye_index=1),
            left,
            right,
        )

    def render(
        self, pose: Pose2D, condition: Condition, *, stamp_ns: int = 0, sequence: int = 0
    ) -> StereoFrame:
        """A :class:`StereoFrame` at base pose ``pose`` (world frame) under ``condition``."""
        view = self.render_view(pose, condition, sequence=sequence)
        return StereoFrame(
            stamp_ns=stamp_ns,
            left=view.left,
            right=view.right,
            calibration=self.calibration,
            sequence=sequence,
            original_stamp_ns=stamp_ns,
        )


def _row_spans(
    px: NDArray[np.float64], py: NDArray[np.float64], y0: int, y1: int
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """For the convex outline (px, py) and image rows y0..y1-1: per row, the column range
    [lo, hi] (as (rows, 1) arrays) of the pixel centres inside (empty rows get lo > hi).

    Each edge bounds the columns on one side by a line ``u = m * v + k``; the span is the
    largest left bound and the smallest right bound (a handful of vector operations per tile)."""
    xs, ys = px.tolist(), py.tolist()
    n = len(xs)
    area2 = sum(xs[i] * ys[(i + 1) % n] - xs[(i + 1) % n] * ys[i] for i in range(n))
    orientation = 1.0 if area2 > 0 else -1.0
    rows = np.arange(y0, y1, dtype=np.float32)
    lo = np.full(len(rows), -np.inf, np.float32)
    hi = np.full(len(rows), np.inf, np.float32)
    for i in range(n):
        ax, ay, bx, by = xs[i], ys[i], xs[(i + 1) % n], ys[(i + 1) % n]
        # Inside edge i: a_u * u + a_v * v + c >= 0, loosened by the tolerance (pixels).
        a_u = orientation * (ay - by)
        a_v = orientation * (bx - ax)
        norm = math.hypot(a_u, a_v)
        if norm == 0.0:
            continue
        c = -(a_u * ax + a_v * ay) + EDGE_TOLERANCE_PX * norm
        if a_u == 0.0:  # horizontal edge: rows on its outer side are empty
            outside = a_v * rows + c < 0
            lo[outside] = np.inf
            continue
        bound = rows * np.float32(-a_v / a_u) + np.float32(-c / a_u)
        if a_u > 0:
            np.maximum(lo, bound, out=lo)
        else:
            np.minimum(hi, bound, out=hi)
    return lo[:, None], hi[:, None]


def _clip_near(cam: NDArray[np.float64]) -> NDArray[np.float64]:
    """The polygon ``cam`` (N, 3) clipped to z >= NEAR_M (Sutherland-Hodgman, one plane)."""
    z = cam[:, 2]
    if (z >= NEAR_M).all():
        return cam
    out: list[NDArray[np.float64]] = []
    n = len(cam)
    for i in range(n):
        p, q = cam[i], cam[(i + 1) % n]
        p_in, q_in = p[2] >= NEAR_M, q[2] >= NEAR_M
        if p_in:
            out.append(p)
        if p_in != q_in:
            t = (NEAR_M - p[2]) / (q[2] - p[2])
            out.append(p + t * (q - p))
    return np.array(out) if out else np.zeros((0, 3))
