"""TUM trajectory files: one pose per line, ``timestamp tx ty tz qx qy qz qw``.

Timestamps are seconds (any number of decimals); positions metres; the quaternion is Hamilton
(x, y, z, w). Lines starting with ``#`` and blank lines are comments; a first line of column names
(no number in it) is a header. A line of 9 columns is read as an integer index followed by the
8 TUM columns. Readers check every value and name the file and line.
"""

from __future__ import annotations

import decimal
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from robotstack.clock import ns_to_seconds
from robotstack.errors import InputError
from robotstack.geometry import (
    Pose2D,
    matrices_to_quaternions,
    quaternion_to_yaw,
    yaw_to_quaternion,
)
from robotstack.outputs import atomic_output
from robotstack.textfile import read_text

_INT64 = np.iinfo(np.int64)
TUM_COLUMNS = ("timestamp", "tx", "ty", "tz", "qx", "qy", "qz", "qw")


@dataclass(frozen=True)
class Trajectory:
    """A stamped trajectory: ``stamps_ns`` (N,) int64 and ``rows`` (N, 7) of
    ``tx ty tz qx qy qz qw``. Stamps strictly increase."""

    stamps_ns: NDArray[np.int64]
    rows: NDArray[np.float64]

    def __post_init__(self) -> None:
        if self.rows.ndim != 2 or self.rows.shape[1] != 7:
            raise InputError(f"trajectory rows must be (N, 7), got {self.rows.shape}")
        if len(self.stamps_ns) != len(self.rows):
            raise InputError("trajectory stamps and rows differ in length")
        if len(self.stamps_ns) > 1 and np.any(np.diff(self.stamps_ns) <= 0):
            index = int(np.argmax(np.diff(self.stamps_ns) <= 0)) + 1
            raise InputError(f"stamps do not strictly increase at pose {index}")

    def __len__(self) -> int:
        return len(self.stamps_ns)

    @staticmethod
    def from_poses2d(stamps_ns: Sequence[int], poses: Sequence[Pose2D]) -> Trajectory:
        """A planar trajectory (z = 0, rotation about +z only)."""
        rows = np.array(
            [(p.x, p.y, 0.0, *yaw_to_quaternion(p.yaw)) for p in poses], dtype=np.float64
        ).reshape(-1, 7)
        return Trajectory(np.asarray(stamps_ns, dtype=np.int64), rows)

    def poses2d(self) -> list[Pose2D]:
        """Planar projection of each pose (x, y, yaw)."""
        return [Pose2D(r[0], r[1], quaternion_to_yaw(r[3], r[4], r[5], r[6])) for r in self.rows]

    def positions(self) -> NDArray[np.float64]:
        """(N, 3) positions in metres."""
        return self.rows[:, :3].copy()


def _is_header(text: str) -> bool:
    """True for a line of column names: no field of it is a number."""
    for part in text.split():
        try:
            float(part)
        except ValueError:
            continue
        return False
    return True


def _parse_line(text: str, where: str) -> tuple[int, list[float]]:
    parts = text.split()
    if len(parts) == 9:
        if not parts[0].isdigit():
            raise InputError(
                f"a 9-column line starts with an integer index, got {parts[0]!r}",
                source=where,
                field="index",
            )
        parts = parts[1:]
    if len(parts) != 8:
        raise InputError(
            f"expected 8 columns ({' '.join(TUM_COLUMNS)}), or 9 with a leading index, "
            f"got {len(parts)}",
            source=where,
        )
    values: list[float] = []
    for name, part in zip(TUM_COLUMNS, parts, strict=True):
        try:
            value = float(part)
        except ValueError:
            raise InputError(f"not a number: {part!r}", source=where, field=name) from None
        if not math.isfinite(value):
            raise InputError(f"not finite: {part!r}", source=where, field=name)
        values.append(value)
    quat_norm = math.sqrt(sum(v * v for v in values[4:8]))
    if abs(quat_norm - 1.0) > 1e-3:
        raise InputError(
            f"quaternion norm is {quat_norm:.6f}, expected 1", source=where, field="qx qy qz qw"
        )
    stamp_ns = _stamp_ns(parts[0])
    if not _INT64.min <= stamp_ns <= _INT64.max:
        raise InputError(
            f"{parts[0]} s does not fit int64 nanoseconds (within about 292 years of 0)",
            source=where,
            field="timestamp",
        )
    return stamp_ns, values[1:]


def _stamp_ns(text: str) -> int:
    """Seconds as written (``1700000000.123456789``) to exact integer nanoseconds."""
    return int((decimal.Decimal(text) * 1_000_000_000).to_integral_value())


def read_tum(path: str | Path) -> Trajectory:
    """Read a TUM file; raise :class:`InputError` naming the file and line on bad input."""
    path = Path(path)
    text = read_text(path, "trajectory")
    stamps: list[int] = []
    rows: list[list[float]] = []
    first = True
    for number, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        if first and _is_header(stripped):
            first = False
            continue
        first = False
        where = f"{path}:{number}"
        stamp, row = _parse_line(stripped, where)
        if stamps and stamp <= stamps[-1]:
            raise InputError(
                f"timestamp {ns_to_seconds(stamp):.9f} s does not increase",
                source=where,
                field="timestamp",
            )
        stamps.append(stamp)
        rows.append(row)
    return Trajectory(
        np.array(stamps, dtype=np.int64), np.array(rows, dtype=np.float64).reshape(-1, 7)
    )


def format_tum_line(stamp_ns: int, row: Iterable[float]) -> str:
    """One TUM line; the stamp (>= 0) with nanosecond precision."""
    if stamp_ns < 0:
        raise InputError(f"TUM stamps must not be negative, got {stamp_ns} ns")
    values = " ".join(f"{v:.9g}" for v in row)
    return f"{stamp_ns // 1_000_000_000}.{stamp_ns % 1_000_000_000:09d} {values}"


def write_tum(path: str | Path, trajectory: Trajectory) -> None:
    """Write a TUM file (atomically, :func:`robotstack.outputs.atomic_output`; an existing file
    is replaced: the caller checked it)."""
    path = Path(path)
    lines = [
        format_tum_line(int(s), r)
        for s, r in zip(trajectory.stamps_ns, trajectory.rows, strict=True)
    ]
    with atomic_output(path, force=True) as temporary:
        temporary.write_text("".join(line + "\n" for line in lines), encoding="utf-8")


def trajectory_from_matrices(
    stamps_ns: NDArray[np.int64], poses: NDArray[np.float64]
) -> Trajectory:
    """A trajectory of (N, 4, 4) poses."""
    rows = np.hstack([poses[:, :3, 3], matrices_to_quaternions(poses[:, :3, :3])])
    return Trajectory(np.asarray(stamps_ns, dtype=np.int64), rows)
