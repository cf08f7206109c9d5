"""The per-step trace of the selector and its CSV export (for a Fig. 4-style plot)."""

from __future__ import annotations

import csv
import enum
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from robotstack.clock import ns_to_seconds
from robotstack.errors import InputError
from robotstack.geometry import Pose2D


class SelectionStatus(enum.Enum):
    """Outcome of one selector step. Only SELECTED carries a pose; every other status means
    the localization is invalid at this step and the robot must stop."""

    SELECTED = "selected"
    #: Fewer than w pose differences from the interoceptive sensor, or every valid map is still
    #: filling its window (at the start or after a re-initialization): nothing is compared yet.
    WARMING_UP = "warming_up"
    #: The interoceptive estimate is missing, LOST or stale at this step.
    NO_ODOMETRY = "no_odometry"
    #: The valid set M_pos is empty.
    NO_VALID_MAP = "no_valid_map"
    #: Every compared valid map is late at this step (see ``InputState.LATE``): M_pos is not
    #: empty, but no map has a fresh pose to select.
    NO_FRESH_MAP = "no_fresh_map"


class InputState(enum.Enum):
    """What a source delivered at a step."""

    OK = "ok"
    LOST = "lost"
    INITIALIZING = "initializing"
    #: The newest pose is older than ``max_age_s`` but not than ``max_gap_s``: not compared at
    #: this step, its window and its place in M_pos are kept.
    LATE = "late"
    #: The newest pose is older than ``max_gap_s`` at the step (and than ``max_age_s``).
    STALE = "stale"
    #: No estimate at all for this step.
    ABSENT = "absent"


@dataclass(frozen=True, slots=True)
class MapTrace:
    """One map at one step.

    ``v``, ``v_d`` (m) and ``v_theta`` (rad) are eqs. (4), (2), (3); ``None`` while the map's or
    the interoceptive window holds fewer than w differences. ``window_fill`` counts the map's
    consecutive per-step differences (capped at w). ``valid`` is membership of M_pos after this
    step; ``pending`` marks a valid map not compared yet (valid since the start or a
    re-initialization, its window still filling). ``event`` says why the map changed state at
    this step (``None`` when it did not; several events are joined by ``; ``). ``age_s`` is the
    step stamp minus the estimate's stamp (``None`` when absent); ``pose`` the pose compared at
    this step (map frame, brought to the odometry's stamp; ``None`` when missing).
    """

    input: InputState
    window_fill: int
    v: float | None
    v_d: float | None
    v_theta: float | None
    valid: bool
    event: str | None
    pending: bool = False
    age_s: float | None = None
    pose: Pose2D | None = None


@dataclass(frozen=True, slots=True)
class StepTrace:
    """One selector step: index since start (or reset), stamp (ns), outcome, selected map,
    the interoceptive input state and one :class:`MapTrace` per map in configuration order.
    ``selected_stamp_ns`` is the selected estimate's own stamp; ``odom_pose`` and ``odom_age_s``
    the interoceptive pose (frame ``odom``) and its age at the step."""

    step: int
    stamp_ns: int
    status: SelectionStatus
    selected: str | None
    odom_input: InputState
    maps: Mapping[str, MapTrace]
    selected_stamp_ns: int | None = None
    odom_pose: Pose2D | None = None
    odom_age_s: float | None = None

    @property
    def valid(self) -> tuple[str, ...]:
        """M_pos after this step, in configuration order."""
        return tuple(name for name, m in self.maps.items() if m.valid)


#: Per-map columns of the trace CSV, each written as ``<map>.<column>``.
MAP_COLUMNS = (
    "input",
    "age_s",
    "x",
    "y",
    "yaw",
    "window_fill",
    "v",
    "v_d",
    "v_theta",
    "valid",
    "pending",
    "event",
)
#: Leading columns of the trace CSV.
STEP_COLUMNS = (
    "step",
    "stamp_ns",
    "stamp_s",
    "status",
    "selected",
    "selected_stamp_s",
    "valid_set",
    "odom_input",
    "odom_age_s",
    "odom_x",
    "odom_y",
    "odom_yaw",
)


def _number(value: float | None) -> str:
    return "" if value is None else f"{value:.9g}"


def _pose(pose: Pose2D | None) -> list[str]:
    return ["", "", ""] if pose is None else [_number(pose.x), _number(pose.y), _number(pose.yaw)]


def write_trace_csv(
    path: str | Path,
    records: Sequence[StepTrace],
    *,
    extra_columns: Mapping[str, Sequence[float | None]] | None = None,
) -> None:
    """Write the trace as CSV: one row per step, :data:`STEP_COLUMNS`, then ``<map>.<column>``
    for each map and :data:`MAP_COLUMNS`, then ``extra_columns`` (name -> one value per step,
    e.g. ``map1.error_m``). Empty cells mean "not defined at this step"."""
    path = Path(path)
    extra = dict(extra_columns or {})
    for name, values in extra.items():
        if len(values) != len(records):
            raise InputError(
                f"has {len(values)} values for {len(records)} steps", source=str(path), field=name
            )
    names = list(records[0].maps) if records else []
    header = [*STEP_COLUMNS, *(f"{m}.{c}" for m in names for c in MAP_COLUMNS), *extra]
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        for index, record in enumerate(records):
            writer.writerow(_row(record, names, (values[index] for values in extra.values())))
    tmp.replace(path)


def _row(record: StepTrace, names: Sequence[str], extra: Iterable[float | None]) -> list[str]:
    row = [
        str(record.step),
        str(record.stamp_ns),
        f"{ns_to_seconds(record.stamp_ns):.9f}",
        record.status.value,
        record.selected or "",
        ""
        if record.selected_stamp_ns is None
        else f"{ns_to_seconds(record.selected_stamp_ns):.9f}",
        ";".join(record.valid),
        record.odom_input.value,
        _number(record.odom_age_s),
        *_pose(record.odom_pose),
    ]
    for name in names:
        m = record.maps[name]
        row += [
            m.input.value,
            _number(m.age_s),
            *_pose(m.pose),
            str(m.window_fill),
            _number(m.v),
            _number(m.v_d),
            _number(m.v_theta),
            "1" if m.valid else "0",
            "1" if m.pending else "0",
            m.event or "",
        ]
    row += [_number(value) for value in extra]
    return row


def error_columns(errors: Mapping[str, Iterable[float]]) -> dict[str, list[float | None]]:
    """Per-step errors (m, NaN where there is none) as extra trace CSV columns
    ``<label>.error_m`` (an empty cell where there is none)."""
    return {
        f"{label}.error_m": [float(x) if math.isfinite(x) else None for x in values]
        for label, values in errors.items()
    }
