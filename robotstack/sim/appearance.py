"""The appearance of a world under one condition: albedo x illumination, baked into textures.

Illumination (relative, 1.0 ~ a well-lit office) at a surface point is the sum of

- ``ambient`` (inter-reflected light, everywhere),
- each lit lamp: ``intensity * group_level * (0.35 + 0.65 * lambert) / (1 + (d / radius)^2)``,
  times ``SHADOW_LEVEL`` where furniture (a box) stands between the lamp and the point,
- diffuse daylight from the nearest window aperture:
  ``daylight * exp(-d / daylight_decay_m) * (0.4 + 0.6 * facing)``,
- direct sun: ``sun * lambert_sun`` where the ray towards the sun passes through an aperture
  (through the gaps between the blind slats for ``sun_pattern = "slats"``) and no furniture
  stands in its way.

Aperture surfaces (the windows) get ``0.7 *`` that plus a glow of ``0.9 * daylight`` (the bright
sky, or backlit slats).
The camera response maps radiance to grey level: ``black_level + gain * albedo * illumination``,
clipped to 0..255 (bright sun saturates, as it does on a real sensor). Per-frame sensor effects
(noise, vignetting) are the renderer's.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from robotstack.sim.conditions import Condition
from robotstack.sim.world import Box, Surface, World

#: Sample density (per metre) of the smooth illumination terms and of the sun patches.
SMOOTH_SAMPLES_PER_M = 8.0
SUN_SAMPLES_PER_M = 60.0
MIN_LEVEL_PX = 16
#: Share of a lamp's light that still reaches a point in the shadow of a box (bounce light).
SHADOW_LEVEL = 0.1
#: Length (m) of the ray towards the sun tested for furniture in the way, and the sample
#: density (per metre) of the furniture's sun shadows.
SUN_RAY_M = 40.0
SHADOW_SAMPLES_PER_M = 12.0
MAX_LEVELS = 7


@dataclass(frozen=True)
class SurfaceAppearance:
    """Baked grey-level texture of one surface and its mip pyramid (``levels[0]`` full size);
    no levels where the surface is not there under the condition (``Surface.present``)."""

    surface: Surface
    texture: str
    levels: tuple[NDArray[np.uint8], ...]


def _grid(
    surface: Surface,
    samples_per_m: float,
    window: tuple[float, float, float, float] | None = None,
) -> tuple[NDArray[np.float64], int, int]:
    """World points (H*W, 3) at the centres of a ``samples_per_m`` grid over the surface, or over
    ``window`` = (s0, t0, s1, t1) in surface metres."""
    s0, t0, s1, t1 = window or (0.0, 0.0, surface.width_m, surface.height_m)
    nw = max(2, round((s1 - s0) * samples_per_m))
    nh = max(2, round((t1 - t0) * samples_per_m))
    s = s0 + (np.arange(nw) + 0.5) * ((s1 - s0) / nw)
    t = t0 + (np.arange(nh) + 0.5) * ((t1 - t0) / nh)
    ss, tt = np.meshgrid(s, t)
    points = (
        surface.origin[None, :]
        + ss.reshape(-1, 1) * surface.u[None, :]
        + tt.reshape(-1, 1) * surface.v[None, :]
    )
    return points, nh, nw


def _closest_on(aperture: Surface, points: NDArray[np.float64]) -> NDArray[np.float64]:
    rel = points - aperture.origin
    a = np.clip(rel @ aperture.u, 0.0, aperture.width_m)
    b = np.clip(rel @ aperture.v, 0.0, aperture.height_m)
    return aperture.origin + a[:, None] * aperture.u + b[:, None] * aperture.v


def blocked_by_boxes(
    boxes: tuple[Box, ...], points: NDArray[np.float64], ends: NDArray[np.float64]
) -> NDArray[np.bool_]:
    """For each segment ``points[i] -> ends[i]`` (or to one shared end (3,)), whether a box
    stands in the way (slab test against the boxes at once; a point on a box's own face is not
    blocked by that face)."""
    if not boxes or len(points) == 0:
        return np.zeros(len(points), dtype=bool)
    lo = np.array([b.lo for b in boxes])[:, None, :]  # (B, 1, 3)
    hi = np.array([b.hi for b in boxes])[:, None, :]
    direction = (np.broadcast_to(ends, points.shape) - points)[None]  # (1, N, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        inverse = 1.0 / direction
        t0 = (lo - points[None]) * inverse
        t1 = (hi - points[None]) * inverse
    near = np.nan_to_num(np.minimum(t0, t1), nan=-np.inf)
    far = np.nan_to_num(np.maximum(t0, t1), nan=np.inf)
    enter = near.max(axis=2)
    leave = far.min(axis=2)
    blocked = (leave - enter > 1e-3) & (leave > 1e-3) & (enter < 1.0 - 1e-3)
    return np.asarray(blocked.any(axis=0))


def _boxes_near(
    world: World, points: NDArray[np.float64], end: NDArray[np.float64]
) -> tuple[Box, ...]:
    """The boxes that can block a segment from ``points`` to ``end`` (bounding-box overlap)."""
    lo = np.minimum(points.min(axis=0), end)
    hi = np.maximum(points.max(axis=0), end)
    return tuple(b for b in world.boxes if (b.lo <= hi).all() and (b.hi >= lo).all())


def smooth_illumination(
    world: World, condition: Condition, surface: Surface, points: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Ambient + lamps + diffuse daylight (relative illumination) at ``points`` (N, 3)."""
    normal = surface.normal
    light = np.full(len(points), world.lighting.ambient)
    for lamp in world.lamps:
        level = condition.lamps.get(lamp.group, 0.0) * lamp.intensity
        if level <= 0:
            continue
        d = lamp.position - points
        dist = np.maximum(np.linalg.norm(d, axis=1), 1e-6)
        lambert = np.clip((d @ normal) / dist, 0.0, 1.0)
        shadow = blocked_by_boxes(_boxes_near(world, points, lamp.position), points, lamp.position)
        visible = np.where(shadow, SHADOW_LEVEL, 1.0)
        light += visible * level * (0.35 + 0.65 * lambert) / (1.0 + (dist / lamp.radius_m) ** 2)
    apertures = [s for s in world.surfaces if s.aperture]
    if condition.daylight > 0 and apertures:
        best = np.zeros(len(points))
        for aperture in apertures:
            c = _closest_on(aperture, points)
            d = c - points
            dist = np.maximum(np.linalg.norm(d, axis=1), 1e-6)
            facing = np.clip((d @ normal) / dist, 0.0, 1.0)
            term = np.exp(-dist / world.lighting.daylight_decay_m) * (0.4 + 0.6 * facing)
            best = np.maximum(best, term)
        light += condition.daylight * best
    if surface.aperture:
        light = 0.7 * light + 0.9 * condition.daylight
    return light


def sun_illumination(
    world: World,
    condition: Condition,
    surface: Surface,
    points: NDArray[np.float64],
    *,
    shadows: bool = True,
) -> NDArray[np.float64] | None:
    """Direct sun (relative illumination) at ``points``, or ``None`` where none falls on the
    surface at all; ``shadows=False`` leaves out the furniture in the way."""
    if condition.sun <= 0 or condition.sun_pattern == "none" or surface.aperture:
        return None
    sun = world.lighting.sun_direction
    lambert = float(surface.normal @ sun)
    if lambert <= 0:
        return None
    lit = np.zeros(len(points), dtype=bool)
    for aperture in (s for s in world.surfaces if s.aperture):
        towards = float(sun @ aperture.normal)
        if towards >= 0:  # the sun must lie behind the window, outside
            continue
        t = ((aperture.origin - points) @ aperture.normal) / towards
        hit = points + t[:, None] * sun
        rel = hit - aperture.origin
        a, b = rel @ aperture.u, rel @ aperture.v
        inside = (t > 0) & (a >= 0) & (a <= aperture.width_m) & (b >= 0)
        inside &= b <= aperture.height_m
        if condition.sun_pattern == "slats":
            phase = np.mod(b / world.lighting.slat_pitch_m, 1.0)
            inside &= phase < world.lighting.slat_open_fraction
        lit |= inside
    if not lit.any():
        return None
    if shadows:
        candidates = np.nonzero(lit)[0]
        towards_sun = points[candidates] + SUN_RAY_M * sun
        lit[candidates[blocked_by_boxes(world.boxes, points[candidates], towards_sun)]] = False
        if not lit.any():
            return None
    return condition.sun * lambert * lit.astype(np.float64)


def _sun_image(
    world: World, condition: Condition, surface: Surface, shape: tuple[int, ...]
) -> NDArray[np.float32] | None:
    """Sun on the surface at texture size: found on a coarse grid (without slats), then the
    window pattern sampled finely over the lit part, times the furniture's shadows sampled at
    ``SHADOW_SAMPLES_PER_M`` (soft-edged, as under a real sun)."""
    coarse_rate = 4.0
    open_sky = Condition(
        condition.id, condition.name, "", "", sun=condition.sun, sun_pattern="open"
    )
    points, nh, nw = _grid(surface, coarse_rate)
    coarse = sun_illumination(world, open_sky, surface, points)
    if coarse is None:
        return None
    rows, cols = np.nonzero(coarse.reshape(nh, nw))
    margin = 0.5
    step_s, step_t = surface.width_m / nw, surface.height_m / nh
    window = (
        max(0.0, cols.min() * step_s - margin),
        max(0.0, rows.min() * step_t - margin),
        min(surface.width_m, (cols.max() + 1) * step_s + margin),
        min(surface.height_m, (rows.max() + 1) * step_t + margin),
    )
    rate = min(SUN_SAMPLES_PER_M, surface.px_per_m)
    points, nh, nw = _grid(surface, rate, window)
    fine = sun_illumination(world, condition, surface, points, shadows=False)
    if fine is None:
        return None
    image = np.zeros(shape, np.float32)
    sx, sy = shape[1] / surface.width_m, shape[0] / surface.height_m
    x0, y0 = round(window[0] * sx), round(window[1] * sy)
    x1, y1 = round(window[2] * sx), round(window[3] * sy)
    size = (x1 - x0, y1 - y0)
    patch = fine.reshape(nh, nw).astype(np.float32)
    image[y0:y1, x0:x1] = cv2.resize(patch, size, interpolation=cv2.INTER_LINEAR)
    points, nh, nw = _grid(surface, SHADOW_SAMPLES_PER_M, window)
    ends = points + SUN_RAY_M * world.lighting.sun_direction
    free = (~blocked_by_boxes(world.boxes, points, ends)).astype(np.float32).reshape(nh, nw)
    image[y0:y1, x0:x1] *= cv2.resize(free, size, interpolation=cv2.INTER_LINEAR)
    return image


def _resize(
    values: NDArray[np.float64], nh: int, nw: int, shape: tuple[int, ...]
) -> NDArray[np.float32]:
    image = values.reshape(nh, nw).astype(np.float32)
    return np.asarray(
        cv2.resize(image, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR), np.float32
    )


def bake_surface(world: World, condition: Condition, index: int) -> SurfaceAppearance:
    """Albedo x illumination through the camera response, for surface ``index``."""
    surface = world.surfaces[index]
    if not surface.present(condition):
        return SurfaceAppearance(surface, "", ())
    texture = surface.texture_for(condition)
    albedo = world.albedo(index, texture)
    points, nh, nw = _grid(surface, SMOOTH_SAMPLES_PER_M)
    light = _resize(smooth_illumination(world, condition, surface, points), nh, nw, albedo.shape)
    sun = _sun_image(world, condition, surface, albedo.shape)
    if sun is not None:
        light += sun
    grey = condition.black_level + condition.gain * albedo.astype(np.float32) * light
    baked = np.clip(grey, 0, 255).astype(np.uint8)
    greys = [baked]
    while len(greys) < MAX_LEVELS and min(greys[-1].shape) >= 2 * MIN_LEVEL_PX:
        greys.append(np.asarray(cv2.pyrDown(greys[-1]), np.uint8))
    return SurfaceAppearance(surface, texture, tuple(greys))


class Appearance:
    """All surfaces of ``world`` as they look under ``condition`` (baked on construction)."""

    def __init__(self, world: World, condition: Condition) -> None:
        self.world = world
        self.condition = condition
        self.surfaces = tuple(bake_surface(world, condition, i) for i in range(len(world.surfaces)))


_CACHE: dict[tuple[int, int], Appearance] = {}


def appearance_of(world: World, condition: Condition) -> Appearance:
    """The (cached) appearance of ``world`` under ``condition``."""
    key = (id(world), condition.id)
    cached = _CACHE.get(key)
    if cached is None or cached.world is not world:
        cached = Appearance(world, condition)
        _CACHE[key] = cached
    return cached
