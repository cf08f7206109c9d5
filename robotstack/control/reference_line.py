"""The reference line the waypoint follower drives along (paper 001, equation 1).

A reference line is the ordered list of keyframe positions of a map, in driving order, as a
polyline in the map frame (m). Each vertex also carries a yaw (rad): the keyframe's heading when
known, otherwise the direction of the line there. Arc length ``s`` (m) runs from 0 at the first
vertex to :attr:`ReferenceLine.length_m` at the last.

Route files (``read_route``) are parsed, never executed. Two formats, chosen by the suffix:

- ``.csv``: one vertex per row, ``x,y`` or ``x,y,yaw`` (m, m, rad); an optional header row
  naming the columns (``x,y`` or ``x,y,yaw``); blank lines and lines starting with ``#`` skipped.
- anything else (``.tum``, ``.txt``): a TUM trajectory (``timestamp tx ty tz qx qy qz qw``), as
  written by ``robotstack map``/``localize``; the vertex yaw is the pose's yaw, z is dropped.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from robotstack.errors import InputError
from robotstack.geometry import wrap_angles
from robotstack.textfile import read_text
from robotstack.tum import read_tum

#: Segments shorter than this (m) count as zero length (a keyframe repeated in place).
_MIN_SEGMENT_M = 1e-9
CSV_HEADERS = (("x", "y"), ("x", "y", "yaw"))


@dataclass(frozen=True)
class Projection:
    """The point of the line nearest to a position, searched forward from some arc length.

    - ``s_m``: arc length of the nearest point (m), never less than the search start.
    - ``x_m``, ``y_m``: the nearest point (map frame, m).
    - ``segment_index``: the segment ``[i, i+1]`` holding it.
    - ``distance_m``: distance from the position to the nearest point (m, >= 0).
    - ``cross_track_m``: the same distance, signed: positive when the position lies left of the
      line (REP-103: +y of the direction of travel).
    - ``beyond_end_m``: how far the position lies past the last vertex along the last segment's
      direction (m, 0 unless it overshot the end).
    """

    s_m: float
    x_m: float
    y_m: float
    segment_index: int
    distance_m: float
    cross_track_m: float
    beyond_end_m: float


class ReferenceLine:
    """An ordered polyline of keyframe positions with per-vertex yaw and arc length.

    Build with :meth:`from_points` or :func:`read_route`. Immutable after construction.
    """

    __slots__ = ("_arc_m", "_points", "_seg_len", "_yaws", "source")

    def __init__(
        self, points_m: NDArray[np.float64], yaws_rad: NDArray[np.float64], *, source: str
    ) -> None:
        """Use :meth:`from_points`; this takes already validated (N, 2) and (N,) arrays."""
        self.source = source
        self._points = points_m
        self._yaws = yaws_rad
        self._seg_len = np.hypot(*np.diff(points_m, axis=0).T)
        self._arc_m = np.concatenate(([0.0], np.cumsum(self._seg_len)))
        for array in (self._points, self._yaws, self._seg_len, self._arc_m):
            array.setflags(write=False)

    @staticmethod
    def from_points(
        points_m: ArrayLike, yaws_rad: ArrayLike | None = None, *, source: str = "<points>"
    ) -> ReferenceLine:
        """A line through ``points_m`` ((N, 2) or (N, 3) in the map frame, m; z is dropped).

        ``yaws_rad`` (N,) gives each vertex's heading (e.g. the keyframe yaw); when omitted, each
        vertex takes the direction of the segment leaving it (the last one, of the segment
        reaching it). Needs at least two vertices and a non-zero length; ``source`` names the
        data in errors.
        """
        points = np.asarray(points_m, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] not in (2, 3):
            raise InputError(f"points must be (N, 2) or (N, 3), got {points.shape}", source=source)
        points = np.ascontiguousarray(points[:, :2])
        if len(points) < 2:
            raise InputError(f"a line needs at least 2 points, got {len(points)}", source=source)
        bad = ~np.all(np.isfinite(points), axis=1)
        if bad.any():
            raise InputError(f"point {int(np.argmax(bad))} is not finite", source=source)
        if yaws_rad is None:
            yaws = _tangent_yaws(points, source)
        else:
            yaws = np.asarray(yaws_rad, dtype=np.float64).reshape(-1)
            if len(yaws) != len(points):
                raise InputError(
                    f"{len(yaws)} yaws for {len(points)} points", source=source, field="yaw"
                )
            if not np.all(np.isfinite(yaws)):
                index = int(np.argmax(~np.isfinite(yaws)))
                raise InputError(f"yaw {index} is not finite", source=source, field="yaw")
            yaws = wrap_angles(yaws)
        line = ReferenceLine(points, np.ascontiguousarray(yaws), source=source)
        if line.length_m <= _MIN_SEGMENT_M:
            raise InputError("the line has zero length (all points coincide)", source=source)
        return line

    def __len__(self) -> int:
        return len(self._points)

    @property
    def points_m(self) -> NDArray[np.float64]:
        """(N, 2) vertex positions (map frame, m), read-only."""
        return self._points

    @property
    def yaws_rad(self) -> NDArray[np.float64]:
        """(N,) vertex headings (rad, wrapped), read-only."""
        return self._yaws

    @property
    def arc_m(self) -> NDArray[np.float64]:
        """(N,) arc length of each vertex (m), from 0 to :attr:`length_m`, read-only."""
        return self._arc_m

    @property
    def length_m(self) -> float:
        """Total length of the line (m)."""
        return float(self._arc_m[-1])

    def _clamp_s(self, s_m: float) -> float:
        return min(max(s_m, 0.0), self.length_m)

    def segment_at(self, s_m: float) -> int:
        """Index ``i`` of the segment ``[i, i+1]`` holding arc length ``s_m`` (clamped)."""
        s = self._clamp_s(s_m)
        index = int(np.searchsorted(self._arc_m, s, side="right")) - 1
        return min(max(index, 0), len(self._points) - 2)

    def point_at(self, s_m: float) -> tuple[float, float]:
        """The point (m) at arc length ``s_m`` (clamped to the line)."""
        s = self._clamp_s(s_m)
        i = self.segment_at(s)
        length = self._seg_len[i]
        t = 0.0 if length <= _MIN_SEGMENT_M else (s - self._arc_m[i]) / length
        p = self._points[i] + min(max(t, 0.0), 1.0) * (self._points[i + 1] - self._points[i])
        return (float(p[0]), float(p[1]))

    def nearest_vertex_at(self, s_m: float) -> int:
        """The vertex (keyframe) nearest in arc length to ``s_m``: x_N of the paper."""
        i = self.segment_at(s_m)
        s = self._clamp_s(s_m)
        return i if s - self._arc_m[i] <= self._arc_m[i + 1] - s else i + 1

    def vertex_at_or_after(self, s_m: float) -> int:
        """The first vertex whose arc length is >= ``s_m``; the last vertex past the end."""
        index = int(np.searchsorted(self._arc_m, s_m - _MIN_SEGMENT_M, side="left"))
        return min(index, len(self._points) - 1)

    def project(self, x_m: float, y_m: float, *, from_s_m: float, window_m: float) -> Projection:
        """The nearest point to ``(x_m, y_m)`` with arc length in ``[from_s_m, from_s_m +
        window_m]``.

        Searching only forward from the current progress keeps a route that passes near
        itself (a loop back to its start, a figure eight) from snapping to the wrong pass.
        """
        if not (math.isfinite(x_m) and math.isfinite(y_m)):
            raise InputError(f"position ({x_m!r}, {y_m!r}) is not finite")
        if not (math.isfinite(window_m) and window_m >= 0.0):
            raise InputError(f"search window must be finite and >= 0, got {window_m!r}")
        s0 = self._clamp_s(from_s_m)
        s1 = self._clamp_s(s0 + window_m)
        first = self.segment_at(s0)
        last = self.segment_at(s1)
        idx = np.arange(first, last + 1)
        a = self._points[idx]
        d = self._points[idx + 1] - a
        length = self._seg_len[idx]
        safe = np.where(length > _MIN_SEGMENT_M, length, 1.0)
        t_lo = np.clip((s0 - self._arc_m[idx]) / safe, 0.0, 1.0)
        t_hi = np.clip((s1 - self._arc_m[idx]) / safe, 0.0, 1.0)
        rel = np.array([x_m, y_m]) - a
        t_free = np.einsum("ij,ij->i", rel, d) / (safe * safe)
        t = np.where(length > _MIN_SEGMENT_M, np.clip(t_free, t_lo, t_hi), 0.0)
        nearest = a + t[:, None] * d
        dist = np.hypot(x_m - nearest[:, 0], y_m - nearest[:, 1])
        k = int(np.argmin(dist))
        seg = int(idx[k])
        s = max(float(self._arc_m[seg] + t[k] * length[k]), s0)
        dx, dy = float(d[k, 0]), float(d[k, 1])
        rx, ry = x_m - float(nearest[k, 0]), y_m - float(nearest[k, 1])
        side = math.copysign(1.0, dx * ry - dy * rx) if dx * ry - dy * rx != 0.0 else 1.0
        beyond = 0.0
        if seg == len(self._points) - 2 and length[k] > _MIN_SEGMENT_M:
            beyond = max(0.0, float(t_free[k] - 1.0) * float(length[k]))
        return Projection(
            s_m=min(s, s1),
            x_m=float(nearest[k, 0]),
            y_m=float(nearest[k, 1]),
            segment_index=seg,
            distance_m=float(dist[k]),
            cross_track_m=side * float(dist[k]),
            beyond_end_m=beyond,
        )


def _tangent_yaws(points: NDArray[np.float64], source: str) -> NDArray[np.float64]:
    """Per-vertex direction of the line: the segment leaving each vertex (the last vertex takes
    the one reaching it); a zero-length segment (a repeated point) takes the direction of the next
    real segment, trailing ones that of the last real segment."""
    d = np.diff(points, axis=0)
    seg_yaw = np.arctan2(d[:, 1], d[:, 0])
    valid = np.hypot(d[:, 0], d[:, 1]) > _MIN_SEGMENT_M
    if not valid.any():
        raise InputError("the line has zero length (all points coincide)", source=source)
    n = len(d)
    # Index of the next valid segment at or after each one (n where none follows).
    fill = np.where(valid, np.arange(n), n)
    fill = np.minimum.accumulate(fill[::-1])[::-1]
    fill[fill == n] = int(np.flatnonzero(valid)[-1])
    seg_yaw = seg_yaw[fill]
    return np.concatenate((seg_yaw, seg_yaw[-1:]))


def read_route(path: str | Path) -> ReferenceLine:
    """Read a route file (CSV ``x,y[,yaw]`` or TUM, see the module docstring) into a line.

    Errors name the file, the line number and the column.
    """
    path = Path(path)
    if path.suffix.lower() == ".csv":
        return _read_csv_route(path)
    trajectory = read_tum(path)
    poses = trajectory.poses2d()
    points = np.array([(p.x, p.y) for p in poses], dtype=np.float64).reshape(-1, 2)
    yaws = np.array([p.yaw for p in poses], dtype=np.float64)
    return ReferenceLine.from_points(points, yaws, source=str(path))


def _read_csv_route(path: Path) -> ReferenceLine:
    text = read_text(path, "route")
    rows: list[list[float]] = []
    width: int | None = None
    seen_data = False
    for number, raw in enumerate(csv.reader(text.splitlines()), start=1):
        where = f"{path}:{number}"
        cells = [c.strip() for c in raw]
        if not cells or not any(cells) or cells[0].startswith("#"):
            continue
        if not seen_data and tuple(c.lower() for c in cells) in CSV_HEADERS:
            width = len(cells)
            seen_data = True
            continue
        seen_data = True
        if len(cells) not in (2, 3):
            raise InputError(f"expected 2 or 3 columns (x,y[,yaw]), got {len(cells)}", source=where)
        if width is None:
            width = len(cells)
        elif len(cells) != width:
            raise InputError(
                f"expected {width} columns like the rows before, got {len(cells)}", source=where
            )
        row: list[float] = []
        for name, cell in zip(("x", "y", "yaw"), cells, strict=False):
            try:
                value = float(cell)
            except ValueError:
                raise InputError(f"not a number: {cell!r}", source=where, field=name) from None
            if not math.isfinite(value):
                raise InputError(f"not finite: {cell!r}", source=where, field=name)
            row.append(value)
        rows.append(row)
    if not rows:
        raise InputError("route has no points", source=str(path))
    data = np.array(rows, dtype=np.float64)
    yaws = data[:, 2] if data.shape[1] == 3 else None
    return ReferenceLine.from_points(data[:, :2], yaws, source=str(path))
