"""Routes: polylines through the world with rounded corners, sampled by arc length.

A route is given as corner points (m, world frame); each corner is replaced by a circular arc of
``corner_radius_m`` tangent to both legs, so heading is continuous and the curvature is bounded
(a wheelchair can follow it). A closed route returns to its start with the start heading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from robotstack.config import ConfigView
from robotstack.errors import InputError
from robotstack.geometry import Pose2D, wrap_angle
from robotstack.ranges import FINITE


@dataclass(frozen=True)
class _Piece:
    """A straight line (``radius_m`` = 0) or an arc, starting at ``start`` with ``heading``."""

    start_xy: tuple[float, float]
    heading_rad: float
    length_m: float
    curvature_per_m: float  # signed: > 0 turns left

    def pose_at(self, s_m: float) -> Pose2D:
        x0, y0 = self.start_xy
        k = self.curvature_per_m
        h = self.heading_rad
        if k == 0.0:
            return Pose2D(x0 + s_m * math.cos(h), y0 + s_m * math.sin(h), h)
        turned = k * s_m
        x = x0 + (math.sin(h + turned) - math.sin(h)) / k
        y = y0 - (math.cos(h + turned) - math.cos(h)) / k
        return Pose2D(x, y, h + turned)


class Route:
    """A drivable path: ``pose_at(s_m)`` gives the pose (heading along the path) at arc length
    ``s_m`` from the start, wrapping around for a closed route."""

    def __init__(
        self,
        name: str,
        points: list[tuple[float, float]],
        *,
        closed: bool,
        corner_radius_m: float,
        source: str = "",
    ) -> None:
        self.name = name
        self.closed = closed
        self.points = points
        self.corner_radius_m = corner_radius_m
        self._pieces = _build(points, closed, corner_radius_m, source or f"route {name!r}")
        self._starts = np.cumsum([0.0] + [p.length_m for p in self._pieces])

    @property
    def length_m(self) -> float:
        """Total arc length (m)."""
        return float(self._starts[-1])

    @property
    def max_curvature_per_m(self) -> float:
        """Largest absolute curvature (1/m) along the route."""
        return max(abs(p.curvature_per_m) for p in self._pieces)

    def pose_at(self, s_m: float) -> Pose2D:
        """Pose at arc length ``s_m``; wraps for a closed route, clamps for an open one."""
        total = self.length_m
        s_m = s_m % total if self.closed else min(max(s_m, 0.0), total)
        index = int(np.searchsorted(self._starts, s_m, side="right")) - 1
        index = min(max(index, 0), len(self._pieces) - 1)
        return self._pieces[index].pose_at(s_m - float(self._starts[index]))

    def curvature_at(self, s_m: float) -> float:
        """Signed curvature (1/m, > 0 left) at arc length ``s_m``."""
        s_m = s_m % self.length_m if self.closed else min(max(s_m, 0.0), self.length_m)
        index = int(np.searchsorted(self._starts, s_m, side="right")) - 1
        return self._pieces[min(max(index, 0), len(self._pieces) - 1)].curvature_per_m

    def sample(self, spacing_m: float) -> NDArray[np.float64]:
        """(N, 3) poses ``[x, y, yaw]`` every ``spacing_m`` along the route."""
        count = max(2, math.ceil(self.length_m / spacing_m) + (0 if self.closed else 1))
        stations = np.linspace(0.0, self.length_m, count, endpoint=not self.closed)
        return np.array([self.pose_at(float(s)).as_array() for s in stations])


def _build(
    points: list[tuple[float, float]], closed: bool, radius: float, source: str
) -> list[_Piece]:
    pts = np.asarray(points, dtype=np.float64)
    n = len(pts)
    if n < (3 if closed else 2):
        raise InputError(
            f"needs at least {3 if closed else 2} points", source=source, field="points"
        )
    corners = range(n) if closed else range(1, n - 1)
    # Tangent points: for each corner, where the arc leaves the incoming and joins the outgoing leg.
    entry: dict[int, NDArray[np.float64]] = {}
    leave: dict[int, NDArray[np.float64]] = {}
    arcs: dict[int, _Piece] = {}
    for i in corners:
        prev, here, nxt = pts[i - 1], pts[i], pts[(i + 1) % n]
        d_in, d_out = here - prev, nxt - here
        len_in, len_out = float(np.hypot(*d_in)), float(np.hypot(*d_out))
        if len_in == 0 or len_out == 0:
            raise InputError(f"repeated point {i}", source=source, field="points")
        h_in = math.atan2(d_in[1], d_in[0])
        turn = wrap_angle(math.atan2(d_out[1], d_out[0]) - h_in)
        if abs(turn) < 1e-9:
            entry[i] = leave[i] = here
            continue
        if abs(abs(turn) - math.pi) < 1e-6:
            raise InputError(f"route reverses at point {i}", source=source, field="points")
        tangent = radius * math.tan(abs(turn) / 2)
        entry[i] = here - d_in / len_in * tangent
        leave[i] = here + d_out / len_out * tangent
        arcs[i] = _Piece(
            (float(entry[i][0]), float(entry[i][1])),
            h_in,
            radius * abs(turn),
            math.copysign(1.0 / radius, turn),
        )
    pieces: list[_Piece] = []
    legs = range(n) if closed else range(n - 1)
    for i in legs:
        j = (i + 1) % n
        a = leave.get(i, pts[i])
        b = entry.get(j, pts[j])
        d = b - a
        length = float(np.hypot(*d))
        direction = pts[j] - pts[i]
        if float(np.dot(d, direction)) < -1e-9:
            raise InputError(
                f"corner radius {radius} m is too large for the leg from point {i} to {j}",
                source=source,
                field="corner_radius_m",
            )
        heading = math.atan2(direction[1], direction[0])
        if length > 0:
            pieces.append(_Piece((float(a[0]), float(a[1])), heading, length, 0.0))
        if j in arcs:
            pieces.append(arcs[j])
    return pieces


def parse_route(view: ConfigView) -> Route:
    """A :class:`Route` from one ``[[route]]`` table."""
    view.check_known({"name", "points", "closed", "corner_radius_m", "description"})
    name = view.get_str("name")
    raw = view.data.get("points")
    if not isinstance(raw, list) or not all(
        isinstance(p, list) and len(p) == 2 and not any(map(FINITE.problem, p)) for p in raw
    ):
        raise view.error("points", "must be a list of [x, y] pairs (m)")
    points = [(float(p[0]), float(p[1])) for p in raw]
    return Route(
        name,
        points,
        closed=view.get_bool("closed", True),
        corner_radius_m=view.get_float("corner_radius_m", 1.0, positive=True),
        source=f"{view.source}: {view.prefix}",
    )
