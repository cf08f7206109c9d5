"""Procedural albedo textures, generated deterministically from a seed (no image files).

Every generator returns an (H, W) ``uint8`` albedo image (0 black, 255 white) for a surface of a
given size in metres at a given texel density. Textures are multi-scale (shapes from a few
centimetres to half a metre), high in local contrast and never periodic, so that ORB finds many
distinctive corners at every distance from 1 to 8 m and stereo matching finds variation along rows.
"""

from __future__ import annotations

import math
import string
from collections.abc import Callable

import cv2
import numpy as np
from numpy.typing import NDArray

from robotstack.errors import InputError

Image = NDArray[np.uint8]
Generator = Callable[[np.random.Generator, int, int, float], Image]

_FONTS = (
    cv2.FONT_HERSHEY_SIMPLEX,
    cv2.FONT_HERSHEY_DUPLEX,
    cv2.FONT_HERSHEY_COMPLEX,
    cv2.FONT_HERSHEY_TRIPLEX,
    cv2.FONT_HERSHEY_PLAIN,
)
_GLYPHS = string.ascii_uppercase + string.digits


def _low_frequency(
    rng: np.random.Generator, width: int, height: int, cell_px: float, amplitude: float
) -> NDArray[np.float32]:
    """Smooth random field (mean 0) with features about ``cell_px`` across."""
    gw = max(2, math.ceil(width / cell_px) + 1)
    gh = max(2, math.ceil(height / cell_px) + 1)
    grid = rng.uniform(-amplitude, amplitude, (gh, gw)).astype(np.float32)
    return np.asarray(cv2.resize(grid, (width, height), interpolation=cv2.INTER_CUBIC), np.float32)


def _contrasting(rng: np.random.Generator, background: float) -> int:
    """A grey level (0-255) that stands out against ``background`` (0-255)."""
    if background > 128:
        return int(rng.uniform(5, max(6.0, background - 70)))
    return int(rng.uniform(min(250.0, background + 70), 250))


def _scatter_shapes(
    rng: np.random.Generator,
    image: Image,
    px_per_m: float,
    *,
    density_per_m2: float,
    sizes_m: tuple[float, ...],
    kinds: tuple[str, ...],
) -> None:
    """Draw random shapes of several sizes in place; the count per size keeps the coverage of
    every scale alike, so small features do not vanish under large ones."""
    height, width = image.shape
    area_m2 = width * height / px_per_m**2
    for size_m in sizes_m:
        count = int(density_per_m2 * area_m2 * (0.25 / size_m))
        size_px = size_m * px_per_m
        for _ in range(count):
            cx = int(rng.uniform(0, width))
            cy = int(rng.uniform(0, height))
            background = float(image[cy, cx])
            colour = _contrasting(rng, background)
            kind = kinds[int(rng.integers(len(kinds)))]
            s = max(1.5, size_px * rng.uniform(0.5, 1.5))
            _draw(rng, image, kind=kind, cx=cx, cy=cy, s=s, colour=colour)


def _draw(
    rng: np.random.Generator, image: Image, *, kind: str, cx: int, cy: int, s: float, colour: int
) -> None:
    half = max(1, int(s / 2))
    thick = max(1, int(s / 8))
    if kind == "rect":
        w = max(1, int(half * rng.uniform(0.4, 1.6)))
        h = max(1, int(half * rng.uniform(0.4, 1.6)))
        cv2.rectangle(image, (cx - w, cy - h), (cx + w, cy + h), colour, -1)
    elif kind == "frame":
        w = max(2, int(half * rng.uniform(0.5, 1.5)))
        h = max(2, int(half * rng.uniform(0.5, 1.5)))
        cv2.rectangle(image, (cx - w, cy - h), (cx + w, cy + h), colour, thick)
    elif kind == "disc":
        cv2.circle(image, (cx, cy), half, colour, -1, lineType=cv2.LINE_AA)
    elif kind == "ring":
        cv2.circle(image, (cx, cy), half, colour, thick, lineType=cv2.LINE_AA)
    elif kind == "ellipse":
        axes = (half, max(1, int(half * rng.uniform(0.2, 0.8))))
        angle = float(rng.uniform(0, 180))
        cv2.ellipse(image, (cx, cy), axes, angle, 0, 360, colour, -1, lineType=cv2.LINE_AA)
    elif kind == "poly":
        n = int(rng.integers(3, 7))
        angles = np.sort(rng.uniform(0, 2 * math.pi, n))
        radii = half * rng.uniform(0.4, 1.2, n)
        points = np.stack([cx + radii * np.cos(angles), cy + radii * np.sin(angles)], axis=1)
        cv2.fillPoly(image, [points.astype(np.int32)], colour, lineType=cv2.LINE_AA)
    elif kind == "line":
        angle = rng.uniform(0, math.pi)
        dx, dy = half * 1.5 * math.cos(angle), half * 1.5 * math.sin(angle)
        p0 = (int(cx - dx), int(cy - dy))
        p1 = (int(cx + dx), int(cy + dy))
        cv2.line(image, p0, p1, colour, thick, lineType=cv2.LINE_AA)
    elif kind == "text":
        length = int(rng.integers(1, 5))
        text = "".join(_GLYPHS[int(i)] for i in rng.integers(len(_GLYPHS), size=length))
        font = _FONTS[int(rng.integers(len(_FONTS)))]
        scale = max(0.3, s / 30.0)
        org = (cx - int(s * length * 0.3), cy + int(s * 0.3))
        cv2.putText(image, text, org, font, scale, colour, max(1, int(s / 12)), cv2.LINE_AA)
    elif kind == "checker":
        n = int(rng.integers(2, 5))
        cell = max(1, int(s / n))
        other = 255 - colour
        for i in range(n):
            for j in range(n):
                value = colour if (i + j) % 2 == 0 else other
                x0, y0 = cx + i * cell - half, cy + j * cell - half
                cv2.rectangle(image, (x0, y0), (x0 + cell - 1, y0 + cell - 1), value, -1)
    else:  # pragma: no cover - kinds are fixed by the generators below
        raise ValueError(kind)


def _finish(
    rng: np.random.Generator, base: NDArray[np.float32], grain: float, blur_px: float
) -> Image:
    """Add fine grain and a slight blur (a printed/painted look) and quantise."""
    if grain > 0:
        base = base + grain * rng.standard_normal(base.shape, dtype=np.float32)
    if blur_px > 0:
        base = np.asarray(cv2.GaussianBlur(base, (0, 0), blur_px), np.float32)
    return np.clip(base, 0, 255).astype(np.uint8)


def _clutter(
    rng: np.random.Generator,
    width: int,
    height: int,
    px_per_m: float,
    *,
    mean: float,
    kinds: tuple[str, ...],
    density: float,
) -> Image:
    base = mean + _low_frequency(rng, width, height, 0.8 * px_per_m, 40.0)
    base += _low_frequency(rng, width, height, 0.15 * px_per_m, 20.0)
    image = np.clip(base, 0, 255).astype(np.uint8)
    _scatter_shapes(
        rng,
        image,
        px_per_m,
        density_per_m2=density,
        sizes_m=(0.5, 0.3, 0.18, 0.1, 0.06, 0.035),
        kinds=kinds,
    )
    return _finish(rng, image.astype(np.float32), 6.0, 0.6)


def posters(rng: np.random.Generator, width: int, height: int, px_per_m: float) -> Image:
    """Painted wall with posters, notices, signs and scuffs."""
    return _clutter(
        rng,
        width,
        height,
        px_per_m,
        mean=150.0,
        kinds=("rect", "frame", "disc", "ring", "poly", "line", "text", "checker", "ellipse"),
        density=2.2,
    )


def shelves(rng: np.random.Generator, width: int, height: int, px_per_m: float) -> Image:
    """Shelving and cabinets: book spines of varied width (edges across rows), labels, boxes."""
    shade = 110 + _low_frequency(rng, width, height, 0.5 * px_per_m, 30.0)
    image = np.clip(shade, 0, 255).astype(np.uint8)
    shelf_m = 0.38
    y = 0.0
    while y * px_per_m < height:
        y1 = int((y + shelf_m) * px_per_m)
        x = rng.uniform(0, 0.05) * px_per_m
        while x < width:
            spine = rng.uniform(0.015, 0.09) * px_per_m
            top = y1 - int(rng.uniform(0.18, 0.34) * px_per_m)
            if rng.uniform() < 0.85:
                grey = int(rng.uniform(10, 245))
                cv2.rectangle(image, (int(x), top), (int(x + spine), y1 - 2), grey, -1)
            else:
                x += rng.uniform(0.05, 0.25) * px_per_m
            x += spine + 1
        cv2.rectangle(image, (0, y1 - 3), (width, y1), int(rng.uniform(20, 60)), -1)
        y += shelf_m
    _scatter_shapes(
        rng,
        image,
        px_per_m,
        density_per_m2=0.6,
        sizes_m=(0.12, 0.06, 0.035),
        kinds=("text", "rect", "disc"),
    )
    return _finish(rng, image.astype(np.float32), 5.0, 0.5)


def wood(rng: np.random.Generator, width: int, height: int, px_per_m: float) -> Image:
    """Furniture panels: grain streaks, knots, stickers and cable clutter."""
    base = 120 + _low_frequency(rng, width, height, 0.3 * px_per_m, 35.0)
    streaks = cv2.resize(
        rng.uniform(-25, 25, (max(2, height // 3), 8)).astype(np.float32),
        (width, height),
        interpolation=cv2.INTER_LINEAR,
    )
    image = np.clip(base + streaks, 0, 255).astype(np.uint8)
    _scatter_shapes(
        rng,
        image,
        px_per_m,
        density_per_m2=1.8,
        sizes_m=(0.3, 0.15, 0.08, 0.04),
        kinds=("ellipse", "rect", "text", "poly", "line", "ring"),
    )
    return _finish(rng, image.astype(np.float32), 6.0, 0.6)


def carpet(rng: np.random.Generator, width: int, height: int, px_per_m: float) -> Image:
    """Office carpet tiles (0.5 m, each its own shade and pile direction) with stains and marks."""
    tile_px = 0.5 * px_per_m
    base = np.zeros((height, width), np.float32)
    for ty in range(math.ceil(height / tile_px)):
        for tx in range(math.ceil(width / tile_px)):
            y0, x0 = int(ty * tile_px), int(tx * tile_px)
            base[y0 : int(y0 + tile_px), x0 : int(x0 + tile_px)] = rng.uniform(70, 170)
    base += _low_frequency(rng, width, height, 0.07 * px_per_m, 25.0)
    image = np.clip(base, 0, 255).astype(np.uint8)
    _scatter_shapes(
        rng,
        image,
        px_per_m,
        density_per_m2=1.4,
        sizes_m=(0.4, 0.2, 0.1, 0.05),
        kinds=("disc", "ellipse", "poly", "line", "rect", "text"),
    )
    return _finish(rng, image.astype(np.float32), 10.0, 0.7)


def ceiling(rng: np.random.Generator, width: int, height: int, px_per_m: float) -> Image:
    """Suspended ceiling: 0.6 m tiles of varied shade, vents, sprinklers, stains."""
    shade = 180 + _low_frequency(rng, width, height, 0.4 * px_per_m, 25.0)
    image = np.clip(shade, 0, 255).astype(np.uint8)
    tile_px = 0.6 * px_per_m
    for ty in range(math.ceil(height / tile_px) + 1):
        for tx in range(math.ceil(width / tile_px) + 1):
            x0, y0 = int(tx * tile_px), int(ty * tile_px)
            grey = int(rng.uniform(140, 230))
            cv2.rectangle(
                image, (x0 + 2, y0 + 2), (int(x0 + tile_px) - 2, int(y0 + tile_px) - 2), grey, -1
            )
    _scatter_shapes(
        rng,
        image,
        px_per_m,
        density_per_m2=1.2,
        sizes_m=(0.3, 0.12, 0.06),
        kinds=("disc", "ring", "rect", "frame", "ellipse"),
    )
    return _finish(rng, image.astype(np.float32), 5.0, 0.6)


def outdoor_day(rng: np.random.Generator, width: int, height: int, px_per_m: float) -> Image:
    """The view out of the window by day: bright sky, facades with window grids, trees."""
    rows = np.linspace(0, 1, height, dtype=np.float32)[:, None]
    base = (235 - 40 * rows) + np.zeros((1, width), np.float32)
    base += _low_frequency(rng, width, height, 0.6 * px_per_m, 12.0)
    image = np.clip(base, 0, 255).astype(np.uint8)
    x = 0.0
    while x < width:
        w = rng.uniform(0.4, 1.4) * px_per_m
        top = int(height * rng.uniform(0.05, 0.6))
        facade = int(rng.uniform(60, 190))
        cv2.rectangle(image, (int(x), top), (int(x + w), height), facade, -1)
        cell = rng.uniform(0.06, 0.14) * px_per_m
        for wy in np.arange(top + cell * 0.5, height - cell * 0.5, cell * 1.6):
            for wx in np.arange(x + cell * 0.4, x + w - cell, cell * 1.4):
                grey = int(rng.uniform(10, 250))
                cv2.rectangle(image, (int(wx), int(wy)), (int(wx + cell), int(wy + cell)), grey, -1)
        x += w + rng.uniform(0.0, 0.3) * px_per_m
    for _ in range(int(width / px_per_m * 4)):
        cx, cy = int(rng.uniform(0, width)), int(height * rng.uniform(0.4, 1.05))
        radius = int(rng.uniform(0.05, 0.3) * px_per_m)
        cv2.circle(image, (cx, cy), radius, int(rng.uniform(20, 90)), -1, lineType=cv2.LINE_AA)
    return _finish(rng, image.astype(np.float32), 6.0, 0.8)


def outdoor_night(rng: np.random.Generator, width: int, height: int, px_per_m: float) -> Image:
    """The view out of the window at night: near black, a few lit windows and street lights."""
    base = 12 + _low_frequency(rng, width, height, 0.5 * px_per_m, 8.0)
    image = np.clip(base, 0, 255).astype(np.uint8)
    for _ in range(int(width * height / px_per_m**2 * 12)):
        cx, cy = int(rng.uniform(0, width)), int(rng.uniform(0, height))
        w = int(rng.uniform(0.02, 0.1) * px_per_m)
        cv2.rectangle(image, (cx, cy), (cx + w, cy + w), int(rng.uniform(90, 255)), -1)
    return _finish(rng, image.astype(np.float32), 4.0, 1.0)


def _slats(
    rng: np.random.Generator, width: int, height: int, px_per_m: float, *, backlit: bool
) -> Image:
    """Venetian blind slats (5 cm pitch) with per-slat shading, bends, cords and stickers.

    Backlit (by day) the slats glow and the gaps are bright; front-lit (at night) they are dull
    grey. Either way each slat varies along its length, so rows are not constant."""
    pitch = 0.05 * px_per_m
    image = np.zeros((height, width), np.float32)
    y = 0.0
    while y < height:
        y0, y1 = int(y), int(y + pitch * 0.86)
        level = rng.uniform(150, 215) if backlit else rng.uniform(70, 120)
        along = cv2.resize(
            rng.uniform(-35, 35, (1, max(2, width // int(0.12 * px_per_m)))).astype(np.float32),
            (width, max(1, y1 - y0)),
            interpolation=cv2.INTER_LINEAR,
        )
        shade = np.linspace(12, -12, max(1, y1 - y0), dtype=np.float32)[:, None]
        image[y0:y1] = level + along + shade
        gap = 245.0 if backlit else 25.0
        image[y1 : int(y + pitch)] = gap
        y += pitch
    cord_every = 0.55 * px_per_m
    for cx in np.arange(rng.uniform(0.1, 0.3) * px_per_m, width, cord_every):
        jitter = int(rng.uniform(-0.05, 0.05) * px_per_m)
        cv2.line(image, (int(cx) + jitter, 0), (int(cx) + jitter, height), 30.0, 2)
    out = np.clip(image, 0, 255).astype(np.uint8)
    _scatter_shapes(
        rng,
        out,
        px_per_m,
        density_per_m2=0.9,
        sizes_m=(0.2, 0.1, 0.05),
        kinds=("rect", "ellipse", "poly", "line", "text"),
    )
    return _finish(rng, out.astype(np.float32), 4.0, 0.5)


def blinds_day(rng: np.random.Generator, width: int, height: int, px_per_m: float) -> Image:
    """Closed blinds by day: backlit slats with the window's shapes faintly shining through."""
    slats = _slats(rng, width, height, px_per_m, backlit=True)
    through = outdoor_day(rng, width, height, px_per_m)
    blurred = cv2.GaussianBlur(through, (0, 0), 0.03 * px_per_m)
    mixed = cv2.addWeighted(slats, 0.75, blurred, 0.35, -20.0, dtype=cv2.CV_8U)
    return np.asarray(mixed, np.uint8)


def blinds_night(rng: np.random.Generator, width: int, height: int, px_per_m: float) -> Image:
    """Closed blinds at night: front-lit dull slats."""
    return _slats(rng, width, height, px_per_m, backlit=False)


def window_frame(rng: np.random.Generator, width: int, height: int, px_per_m: float) -> Image:
    """Window piers, sills and frames: light paint with dark frame profiles and fittings."""
    image = posters(rng, width, height, px_per_m)
    return np.clip(image.astype(np.int16) + 20, 0, 255).astype(np.uint8)


def plain_floor(rng: np.random.Generator, width: int, height: int, px_per_m: float) -> Image:
    """Light polished concrete: faint, smooth shading only, no corners of its own. Whatever
    structure it shows comes from the light falling on it (sun patches, slat stripes)."""
    base = 165 + _low_frequency(rng, width, height, 0.8 * px_per_m, 6.0)
    return _finish(rng, base, 1.5, 1.0)


def cabinet_doors(rng: np.random.Generator, width: int, height: int, px_per_m: float) -> Image:
    """Rows of plain light cabinet doors (0.6 m wide): faint seams, nothing else."""
    base = 175 + _low_frequency(rng, width, height, 0.8 * px_per_m, 5.0)
    step = 0.6 * px_per_m
    for x in np.arange(step, width, step):
        base[:, int(x) : int(x) + 2] -= 12.0
    return _finish(rng, base, 1.5, 1.0)


def paint_light(rng: np.random.Generator, width: int, height: int, px_per_m: float) -> Image:
    """Plain light paint (grey 200, featureless): for markers and geometry checks."""
    return np.full((height, width), 200, np.uint8)


def paint_dark(rng: np.random.Generator, width: int, height: int, px_per_m: float) -> Image:
    """Plain dark paint (grey 30, featureless): for markers and geometry checks."""
    return np.full((height, width), 30, np.uint8)


GENERATORS: dict[str, Generator] = {
    "posters": posters,
    "shelves": shelves,
    "wood": wood,
    "carpet": carpet,
    "ceiling": ceiling,
    "outdoor_day": outdoor_day,
    "outdoor_night": outdoor_night,
    "blinds_day": blinds_day,
    "blinds_night": blinds_night,
    "window_frame": window_frame,
    "plain_floor": plain_floor,
    "cabinet_doors": cabinet_doors,
    "paint_light": paint_light,
    "paint_dark": paint_dark,
}


def generate(
    name: str, seed: int, width_m: float, height_m: float, px_per_m: float, *, source: str = ""
) -> Image:
    """The albedo texture ``name`` for a ``width_m`` x ``height_m`` surface at ``px_per_m``."""
    try:
        generator = GENERATORS[name]
    except KeyError:
        raise InputError(
            f"unknown texture {name!r} (known: {', '.join(sorted(GENERATORS))})",
            source=source or None,
            field="texture",
        ) from None
    width = max(8, round(width_m * px_per_m))
    height = max(8, round(height_m * px_per_m))
    return generator(np.random.default_rng(seed), width, height, px_per_m)
