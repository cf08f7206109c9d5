"""The simulated world: textured planar rectangles, lamps, routes and conditions, read from TOML.

World frame: x, y on the floor (m), z up, floor at z = 0 (REP-103 axes, the ``map`` frame of the
ground truth). Surfaces are rectangles with a texture; walls are vertical rectangles over a floor
segment ``from -> to`` (seen from the right-hand side of that direction: list a room's walls
clockwise seen from above), boxes are furniture (four outward-facing sides and a top), and the room
adds a floor and a ceiling. A surface with a ``slot`` instead of a ``texture`` shows whatever the
condition puts in that slot (the windows: outdoor scene or blind slats). The file format is
described in ``docs/sim.md``; the built-in worlds live in ``robotstack/sim/worlds/``.
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from robotstack.config import ConfigView, load_toml
from robotstack.errors import InputError
from robotstack.ranges import FINITE
from robotstack.sim import textures
from robotstack.sim.conditions import Condition, find_condition, parse_condition
from robotstack.sim.routes import Route, parse_route

WORLDS_DIR = Path(__file__).parent / "worlds"
Vec3 = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class Surface:
    """A textured rectangle: ``origin`` is the world point (m) of the texture's top-left corner,
    ``u``/``v`` unit vectors along texture columns (right) and rows (down), ``width_m`` x
    ``height_m`` its extent. The visible side is the one ``normal`` points to. Surfaces that
    share a ``pattern`` (and a size) show the very same texture: one product twice, or one
    object in two places. ``present_in`` lists the condition ids under which the surface is there
    at all (movable furniture, e.g. a mobile partition that stands elsewhere at night); ``None``
    means always."""

    name: str
    origin: Vec3
    u: Vec3
    v: Vec3
    width_m: float
    height_m: float
    texture: str | None
    slot: str | None
    px_per_m: float
    aperture: bool = False
    pattern: str | None = None
    present_in: tuple[int, ...] | None = None

    def present(self, condition: Condition) -> bool:
        """Whether the surface is there under ``condition``."""
        return self.present_in is None or condition.id in self.present_in

    @property
    def normal(self) -> Vec3:
        """Unit normal of the visible side (world frame)."""
        return np.cross(self.v, self.u)

    def corners(self) -> NDArray[np.float64]:
        """(4, 3) world corners: top-left, top-right, bottom-right, bottom-left."""
        w, h = self.width_m * self.u, self.height_m * self.v
        o = self.origin
        return np.array([o, o + w, o + w + h, o + h])

    def texture_for(self, condition: Condition) -> str:
        """The texture this surface shows under ``condition``."""
        if self.slot is None:
            assert self.texture is not None
            return self.texture
        try:
            return condition.slots[self.slot]
        except KeyError:
            raise InputError(
                f"condition {condition.label} does not fill slot {self.slot!r} "
                f"used by surface {self.name!r}",
                field="slots",
            ) from None


@dataclass(frozen=True)
class Lamp:
    """A point lamp at ``position`` (m) lighting ``intensity`` (relative) with fall-off
    ``1 / (1 + (d / radius_m)^2)``; ``group`` is switched by conditions."""

    name: str
    group: str
    position: Vec3
    intensity: float
    radius_m: float


@dataclass(frozen=True)
class Box:
    """A piece of furniture as a solid: ``lo`` and ``hi`` (m) are opposite corners of an
    axis-aligned box standing on the floor. Boxes cast the lamps' shadows."""

    name: str
    lo: Vec3
    hi: Vec3


@dataclass(frozen=True)
class Lighting:
    """World-wide lighting parameters: ``ambient`` (relative illumination everywhere), the
    direction towards the sun (azimuth from +x counter-clockwise, elevation, degrees),
    ``daylight_decay_m`` (diffuse daylight falls off as exp(-distance to the window / decay)),
    and the blind slats that stripe the sun (pitch, open fraction)."""

    ambient: float
    sun_azimuth_deg: float
    sun_elevation_deg: float
    daylight_decay_m: float
    slat_pitch_m: float
    slat_open_fraction: float

    @property
    def sun_direction(self) -> Vec3:
        """Unit vector (world) pointing towards the sun."""
        az, el = math.radians(self.sun_azimuth_deg), math.radians(self.sun_elevation_deg)
        return np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])


@dataclass(eq=False)
class World:
    """A loaded world: geometry, lights, routes and conditions. Albedo textures are generated on
    first use from ``seed`` and cached; ``images`` are named albedo images given as they are
    (e.g. fiducial markers, :mod:`robotstack.sim.markers`), added with :meth:`with_surfaces`."""

    name: str
    seed: int
    source: str
    size_m: tuple[float, float]
    height_m: float
    tile_m: float
    floor_tile_m: float
    surfaces: tuple[Surface, ...]
    lamps: tuple[Lamp, ...]
    boxes: tuple[Box, ...]
    lighting: Lighting
    routes: dict[str, Route]
    conditions: tuple[Condition, ...]
    description: str = ""
    images: Mapping[str, NDArray[np.uint8]] = field(default_factory=dict, repr=False)
    _albedo: dict[tuple[int, str], NDArray[np.uint8]] = field(default_factory=dict, repr=False)

    def with_surfaces(
        self, surfaces: Sequence[Surface], images: Mapping[str, NDArray[np.uint8]] | None = None
    ) -> World:
        """A new world with ``surfaces`` added after this world's own, whose textures may name
        a generator or one of ``images``: (H, W) uint8 albedo images used as they are, the
        outermost texel on each side being the frame the renderer samples beyond the surface's
        edge (so H - 2 texels span ``height_m``). This world is left unchanged."""
        named = {**self.images, **(images or {})}
        for surface in surfaces:
            texture = surface.texture
            if texture is not None and texture not in named and texture not in textures.GENERATORS:
                raise InputError(
                    f"unknown texture {texture!r}: neither a generator nor a given image",
                    source=self.source,
                    field=f"surface {surface.name}.texture",
                )
        for name, image in named.items():
            if image.dtype != np.uint8 or image.ndim != 2 or min(image.shape) < 3:
                raise InputError(
                    f"must be a 2-D uint8 image of at least 3x3 texels, got {image.dtype} "
                    f"{image.shape}",
                    source=self.source,
                    field=f"images.{name}",
                )
        return dataclasses.replace(
            self, surfaces=(*self.surfaces, *surfaces), images=named, _albedo={}
        )

    def tile_size_m(self, surface: Surface) -> float:
        """Tile size (m) of ``surface`` for rendering: ``floor_tile_m`` for the room's floor
        and ceiling (seen at grazing angles, they would otherwise make many small tiles),
        ``tile_m`` for the rest."""
        return self.floor_tile_m if surface.name in ("floor", "ceiling") else self.tile_m

    def condition(self, key: str | int) -> Condition:
        """A condition by id or name."""
        return find_condition(self.conditions, key, source=self.source)

    def route(self, name: str) -> Route:
        """A route by name."""
        try:
            return self.routes[name]
        except KeyError:
            raise InputError(
                f"unknown route {name!r} (known: {', '.join(sorted(self.routes))})",
                source=self.source,
                field="route",
            ) from None

    def albedo(self, index: int, texture: str) -> NDArray[np.uint8]:
        """Albedo image of surface ``index`` painted with ``texture`` (cached, deterministic:
        the seed mixes the world seed, the surface's pattern, else its name, and the texture
        name)."""
        key = (index, texture)
        if texture in self.images:
            return self.images[texture]
        if key not in self._albedo:
            surface = self.surfaces[index]
            seed = zlib.crc32(f"{self.seed}/{surface.pattern or surface.name}/{texture}".encode())
            self._albedo[key] = textures.generate(
                texture,
                seed,
                surface.width_m,
                surface.height_m,
                surface.px_per_m,
                source=f"{self.source}: surface {surface.name!r}",
            )
        return self._albedo[key]


def _vec(view: ConfigView, key: str, size: int, default: list[float] | None = None) -> list[float]:
    value = view.data.get(key, default)
    if not isinstance(value, list) or len(value) != size or any(map(FINITE.problem, value)):
        raise view.error(key, f"must be a list of {size} finite numbers, got {value!r}")
    return [float(v) for v in value]


def _wall(
    name: str,
    start: list[float],
    end: list[float],
    z: tuple[float, float],
    *,
    texture: str | None,
    slot: str | None,
    px_per_m: float,
    aperture: bool = False,
    pattern: str | None = None,
    present_in: tuple[int, ...] | None = None,
) -> Surface:
    a, b = np.array([start[0], start[1], 0.0]), np.array([end[0], end[1], 0.0])
    length = math.hypot(end[0] - start[0], end[1] - start[1])  # no overflow in squaring
    u = (b - a) / length
    return Surface(
        name,
        np.array([a[0], a[1], z[1]]),
        u,
        np.array([0.0, 0.0, -1.0]),
        length,
        z[1] - z[0],
        texture,
        slot,
        px_per_m,
        aperture,
        pattern,
        present_in,
    )


def _horizontal(
    name: str,
    lo: tuple[float, float],
    hi: tuple[float, float],
    z: float,
    *,
    up: bool,
    texture: str,
    px_per_m: float,
) -> Surface:
    """A horizontal rectangle over ``lo``..``hi`` at height ``z``, facing up or down."""
    if up:
        origin, v = np.array([lo[0], hi[1], z]), np.array([0.0, -1.0, 0.0])
    else:
        origin, v = np.array([lo[0], lo[1], z]), np.array([0.0, 1.0, 0.0])
    return Surface(
        name,
        origin,
        np.array([1.0, 0.0, 0.0]),
        v,
        hi[0] - lo[0],
        hi[1] - lo[1],
        texture,
        None,
        px_per_m,
    )


_TOP_KEYS = frozenset(
    {
        "name",
        "description",
        "seed",
        "room",
        "textures",
        "wall",
        "box",
        "lighting",
        "lamp",
        "route",
        "condition",
    }
)


def parse_world(data: dict[str, object], *, source: str) -> World:
    """A :class:`World` from parsed TOML; every error names ``source`` and the key."""
    root = ConfigView(data, source=source)
    root.check_known(_TOP_KEYS)
    room = root.table("room", required=True)
    room.check_known({"size_m", "height_m", "floor_texture", "ceiling_texture"})
    size = _vec(room, "size_m", 2)
    height = room.get_float("height_m", 3.0, positive=True)
    tex = root.table("textures")
    tex.check_known(
        {"wall_px_per_m", "floor_px_per_m", "ceiling_px_per_m", "tile_m", "floor_tile_m"}
    )
    wall_px = tex.get_float("wall_px_per_m", 150.0, min=10.0, max=1000.0)
    floor_px = tex.get_float("floor_px_per_m", 90.0, min=10.0, max=1000.0)
    ceiling_px = tex.get_float("ceiling_px_per_m", 60.0, min=10.0, max=1000.0)
    surfaces: list[Surface] = [
        _horizontal(
            "floor",
            (0.0, 0.0),
            (size[0], size[1]),
            0.0,
            up=True,
            texture=room.get_str("floor_texture", "carpet"),
            px_per_m=floor_px,
        ),
        _horizontal(
            "ceiling",
            (0.0, 0.0),
            (size[0], size[1]),
            height,
            up=False,
            texture=room.get_str("ceiling_texture", "ceiling"),
            px_per_m=ceiling_px,
        ),
    ]
    for wall in root.tables("wall"):
        wall.check_known(
            {"name", "from", "to", "z_m", "texture", "slot", "aperture", "pattern", "present_in"}
        )
        z = _vec(wall, "z_m", 2, [0.0, height])
        if not z[0] < z[1]:
            raise wall.error("z_m", "bottom must lie below top")
        start, end = _vec(wall, "from", 2), _vec(wall, "to", 2)
        if start == end:
            raise wall.error("to", "wall has zero length")
        if not math.isfinite(math.hypot(end[0] - start[0], end[1] - start[1])):
            raise wall.error("to", "wall is too long to measure (its ends overflow a float)")
        surfaces.append(
            _wall(
                wall.get_str("name"),
                start,
                end,
                (z[0], z[1]),
                **_texture_or_slot(wall),
                px_per_m=wall_px,
                aperture=wall.get_bool("aperture", False),
                pattern=wall.get_str("pattern") if "pattern" in wall.data else None,
                present_in=_condition_ids(wall) if "present_in" in wall.data else None,
            )
        )
    boxes: list[Box] = []
    for box in root.tables("box"):
        box.check_known({"name", "min", "max", "height_m", "texture", "top_texture"})
        name = box.get_str("name")
        lo, hi = _vec(box, "min", 2), _vec(box, "max", 2)
        if not (lo[0] < hi[0] and lo[1] < hi[1]):
            raise box.error("max", "must be greater than min in x and y")
        top = box.get_float("height_m", positive=True)
        texture = box.get_str("texture")
        boxes.append(Box(name, np.array([lo[0], lo[1], 0.0]), np.array([hi[0], hi[1], top])))
        corners = [(lo[0], lo[1]), (hi[0], lo[1]), (hi[0], hi[1]), (lo[0], hi[1])]
        for k in range(4):
            a, b = corners[k], corners[(k + 1) % 4]
            surfaces.append(
                _wall(
                    f"{name}/side{k}",
                    [a[0], a[1]],
                    [b[0], b[1]],
                    (0.0, top),
                    texture=texture,
                    slot=None,
                    px_per_m=wall_px,
                )
            )
        surfaces.append(
            _horizontal(
                f"{name}/top",
                (lo[0], lo[1]),
                (hi[0], hi[1]),
                top,
                up=True,
                texture=box.get_str("top_texture", texture),
                px_per_m=wall_px,
            )
        )
    names = [s.name for s in surfaces]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise InputError(f"duplicate surface name {duplicates[0]!r}", source=source, field="name")
    _check_texture_sizes(surfaces, source)
    light = root.table("lighting")
    light.check_known(
        {
            "ambient",
            "sun_azimuth_deg",
            "sun_elevation_deg",
            "daylight_decay_m",
            "slat_pitch_m",
            "slat_open_fraction",
        }
    )
    lighting = Lighting(
        ambient=light.get_float("ambient", 0.3, min=0.0),
        sun_azimuth_deg=light.get_float("sun_azimuth_deg", 90.0),
        sun_elevation_deg=light.get_float("sun_elevation_deg", 25.0, min=1.0, max=89.0),
        daylight_decay_m=light.get_float("daylight_decay_m", 3.0, positive=True),
        slat_pitch_m=light.get_float("slat_pitch_m", 0.05, positive=True),
        slat_open_fraction=light.get_float("slat_open_fraction", 0.3, min=0.0, max=1.0),
    )
    lamps = []
    for lamp in root.tables("lamp"):
        lamp.check_known({"name", "group", "position", "intensity", "radius_m"})
        lamps.append(
            Lamp(
                lamp.get_str("name"),
                lamp.get_str("group", "interior"),
                np.array(_vec(lamp, "position", 3)),
                lamp.get_float("intensity", 1.0, min=0.0),
                lamp.get_float("radius_m", 2.0, positive=True),
            )
        )
    routes: dict[str, Route] = {}
    for view in root.tables("route"):
        route = parse_route(view)
        if route.name in routes:
            raise view.error("name", f"duplicate route {route.name!r}")
        routes[route.name] = route
    conditions = tuple(parse_condition(view) for view in root.tables("condition"))
    if not conditions:
        raise InputError(
            "a world needs at least one [[condition]]", source=source, field="condition"
        )
    ids = [c.id for c in conditions]
    if len(set(ids)) != len(ids):
        raise InputError("condition ids must be unique", source=source, field="condition.id")
    slots = {s.slot for s in surfaces if s.slot is not None}
    for i, condition in enumerate(conditions):
        for slot in sorted(slots):
            if slot not in condition.slots:
                raise InputError(
                    f"does not fill slot {slot!r}", source=source, field=f"condition[{i}].slots"
                )
        for name in [*condition.slots.values()]:
            if name not in textures.GENERATORS:
                raise InputError(
                    f"unknown texture {name!r}", source=source, field=f"condition[{i}].slots"
                )
    for surface in surfaces:
        unknown = sorted(set(surface.present_in or ()) - set(ids))
        if unknown:
            raise InputError(
                f"unknown condition id {unknown[0]} (known: {', '.join(map(str, ids))})",
                source=source,
                field=f"surface {surface.name}.present_in",
            )
        if surface.texture is not None and surface.texture not in textures.GENERATORS:
            raise InputError(
                f"unknown texture {surface.texture!r} "
                f"(known: {', '.join(sorted(textures.GENERATORS))})",
                source=source,
                field=f"surface {surface.name}.texture",
            )
    return World(
        name=root.get_str("name"),
        seed=root.get_int("seed", 0, min=0),
        source=source,
        size_m=(size[0], size[1]),
        height_m=height,
        tile_m=tex.get_float("tile_m", 2.0, min=0.25, max=50.0),
        floor_tile_m=tex.get_float("floor_tile_m", 4.0, min=0.25, max=50.0),
        surfaces=tuple(surfaces),
        lamps=tuple(lamps),
        boxes=tuple(boxes),
        lighting=lighting,
        routes=routes,
        conditions=conditions,
        description=root.get_str("description", ""),
    )


#: Texels one surface's texture may have (64 Mi: 64 MiB of 8-bit albedo), and all of a world's
#: together: a room of 1e5 m at 90 px/m would otherwise ask the renderer for 8e13 texels.
MAX_SURFACE_TEXELS = 64 * 2**20
MAX_WORLD_TEXELS = 256 * 2**20


def _check_texture_sizes(surfaces: Sequence[Surface], source: str) -> None:
    """Refuse textures the renderer could not hold, naming the surface (its size and px/m)."""
    total = 0.0
    for surface in surfaces:
        texels = surface.width_m * surface.height_m * surface.px_per_m**2
        total += texels
        if texels > MAX_SURFACE_TEXELS:
            raise InputError(
                f"a {surface.width_m:g} x {surface.height_m:g} m surface at "
                f"{surface.px_per_m:g} px/m needs {texels:.3g} texels (at most "
                f"{MAX_SURFACE_TEXELS}): make it smaller or lower [textures] px_per_m",
                source=source,
                field=f"surface {surface.name}",
            )
    if total > MAX_WORLD_TEXELS:
        raise InputError(
            f"the surfaces' textures need {total:.3g} texels together (at most "
            f"{MAX_WORLD_TEXELS}): fewer or smaller surfaces, or lower [textures] px_per_m",
            source=source,
            field="textures",
        )


def _condition_ids(view: ConfigView) -> tuple[int, ...]:
    """``present_in``: a non-empty list of condition ids (checked against the conditions later)."""
    value = view.data["present_in"]
    if (
        not isinstance(value, list)
        or not value
        or not all(isinstance(v, int) and not isinstance(v, bool) for v in value)
    ):
        raise view.error("present_in", "must be a non-empty list of condition ids")
    return tuple(int(v) for v in value)


def _texture_or_slot(view: ConfigView) -> dict[str, str | None]:
    texture = view.data.get("texture")
    slot = view.data.get("slot")
    if (texture is None) == (slot is None):
        raise view.error("texture", "give exactly one of texture or slot")
    return {
        "texture": view.get_str("texture") if texture is not None else None,
        "slot": view.get_str("slot") if slot is not None else None,
    }


def world_names() -> list[str]:
    """Names of the built-in worlds."""
    return sorted(p.stem for p in WORLDS_DIR.glob("*.toml"))


def world_path(name_or_path: str) -> Path:
    """The file of a built-in world name, or the given path of a world file."""
    candidate = Path(name_or_path)
    if candidate.suffix == ".toml" or candidate.exists():
        return candidate
    path = WORLDS_DIR / f"{name_or_path}.toml"
    if not path.exists():
        raise InputError(
            f"unknown world {name_or_path!r} (built in: {', '.join(world_names())}; "
            "or give a path to a .toml world file)",
            field="world",
        )
    return path


@cache
def _load_cached(path: str, mtime_ns: int) -> World:
    del mtime_ns
    return parse_world(load_toml(path), source=path)


def load_world(name_or_path: str) -> World:
    """Load a world by built-in name (``office``) or path; the same file loads once per process
    (textures and baked conditions are shared), reloaded if it changed."""
    path = world_path(name_or_path)
    try:
        mtime = path.stat().st_mtime_ns
    except OSError as exc:
        raise InputError(f"cannot read world: {exc.strerror}", source=str(path)) from exc
    return _load_cached(str(path), mtime)
