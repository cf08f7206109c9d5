"""The demo's results: per-condition files, ``report.json`` (schema in docs/demo.md) and the
Table II print.

Localization error (paper 000, Table II) is reported under two protocols, both in the world
frame (= map 1's frame):

- ``truth``: the planar distance between a pose and the simulator's true pose at the frame's
  stamp; every map is reported, the running condition's own too.
- ``paper``: paper 000's own protocol, which had no ground truth: the distance to the
  localization in the running condition's own map at the same step (frames where that map had
  no pose are left out); the own map's row is zero by construction and omitted. It is what a
  lab can measure on the chair, and it hides the own map's error.
Path-following error (paper 001, Table III) is the distance from the TRUE pose, at every control
cycle, to the whole reference line.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rich.console import Console
from rich.table import Table

from robotstack.control.reference_line import ReferenceLine
from robotstack.errors import InputError
from robotstack.evaluation import ErrorStats as PathStats
from robotstack.geometry import Pose2D
from robotstack.jsondata import json_safe
from robotstack.runtime.demo.session import FrameRecord, RunResult
from robotstack.runtime.demo.settings import CHANGED_REGION_MIN_Y_M
from robotstack.selection.report import SELECTED, ErrorStats, error_stats, format_stats
from robotstack.selection.trace import error_columns, write_trace_csv
from robotstack.tum import Trajectory, write_tum

SCHEMA = "robotstack-demo-report/1"
#: In the changed region a selection counts as right when it is the running condition's own map
#: or a map whose error at that step is below this (m).
RIGHT_MAP_ERROR_M = 0.1


def frame_errors(result: RunResult, reference: str | None = None) -> dict[str, NDArray[np.float64]]:
    """Per-frame planar error (m) of the selected pose (key ``selected``) and of every map's
    pose against the true pose, or with ``reference`` (a map name) against that map's pose at
    the same frame (the paper's protocol); NaN where a pose or the reference is missing."""
    n = len(result.frames)
    errors = {label: np.full(n, np.nan) for label in (SELECTED, *result.map_names)}
    for i, record in enumerate(result.frames):
        truth = record.truth if reference is None else _map_pose(record, reference)
        if truth is None:
            continue
        if record.selected_pose is not None:
            errors[SELECTED][i] = record.selected_pose.distance_to(truth)
        for name in result.map_names:
            pose = _map_pose(record, name)
            if pose is not None:
                at = record.map_truths.get(name, truth) if reference is None else truth
                errors[name][i] = pose.distance_to(at)
    return errors


def _map_pose(record: FrameRecord, name: str) -> Pose2D | None:
    estimate = record.estimates.get(name)
    if estimate is not None and estimate.ok and estimate.pose is not None:
        pose: Pose2D = estimate.pose
        return pose
    return None


def changed_mask(result: RunResult) -> NDArray[np.bool_]:
    """Frames whose true pose lies in the changed region."""
    return np.array([r.truth.y >= CHANGED_REGION_MIN_Y_M for r in result.frames], dtype=bool)


def path_errors_m(result: RunResult) -> NDArray[np.float64]:
    """Distance (m) of the true pose at every control cycle to the whole reference line."""
    line = ReferenceLine.from_points(result.reference_xy, source="reference line")
    return np.array(
        [
            line.project(x, y, from_s_m=0.0, window_m=line.length_m).distance_m
            for x, y in result.path_xy
        ]
    )


def _stats_json(stats: ErrorStats | None) -> dict[str, float | int | None]:
    if stats is None:
        return {"max_m": None, "mean_m": None, "sd_m": None, "count": 0}
    return {"max_m": stats.max_m, "mean_m": stats.mean_m, "sd_m": stats.sd_m, "count": stats.count}


def _own_map(result: RunResult) -> str | None:
    name = f"map{result.condition_id}"
    return name if name in result.map_names else None


def condition_summary(result: RunResult) -> dict[str, Any]:
    """The ``conditions[c]`` entry of report.json."""
    errors = frame_errors(result)
    changed = changed_mask(result)
    n = len(result.frames)
    maps: dict[str, Any] = {}
    for name in result.map_names:
        ok = np.isfinite(errors[name])
        entry = _stats_json(error_stats(errors[name]))
        entry["failure_ratio"] = float(1.0 - ok.mean()) if n else 1.0
        changed_stats = error_stats(np.where(changed, errors[name], np.nan))
        entry["changed_region_max_m"] = None if changed_stats is None else changed_stats.max_m
        entry["changed_region_failure_ratio"] = (
            float(1.0 - ok[changed].mean()) if changed.any() else None
        )
        entry["selected_steps"] = sum(1 for r in result.frames if r.trace.selected == name)
        maps[name] = entry
    selected = _stats_json(error_stats(errors[SELECTED]))
    selected_ok = np.isfinite(errors[SELECTED])
    selected["selected_ratio"] = float(selected_ok.mean()) if n else 0.0
    changed_sel = error_stats(np.where(changed, errors[SELECTED], np.nan))
    selected["changed_region_max_m"] = None if changed_sel is None else changed_sel.max_m
    path = PathStats.of(path_errors_m(result))
    own = _own_map(result)
    right = 0
    judged = 0
    for i, record in enumerate(result.frames):
        if not changed[i] or record.trace.selected is None:
            continue
        judged += 1
        chosen = record.trace.selected
        if chosen == own or errors[chosen][i] < RIGHT_MAP_ERROR_M:
            right += 1
    return {
        "condition": result.condition_id,
        "completed": result.completed,
        "end_reason": result.end_reason,
        "sim_time_s": result.sim_time_s,
        "steps": n,
        "control_cycles": result.cycles,
        "selected": selected,
        "maps": maps,
        "path_error": {"rmse_m": path.rmse, "max_m": path.max, "mean_m": path.mean},
        "changed_region": {
            "min_y_m": CHANGED_REGION_MIN_Y_M,
            "steps": int(changed.sum()),
            "selected_steps": judged,
            "right_map_steps": right,
            "right_map_ratio": (right / judged) if judged else None,
        },
        "paper_protocol": _paper_protocol(result, own),
        "nav_states": dict(result.states),
        "faults": list(result.faults),
        "localization_latency_ms": {
            k: v for k, v in result.localization_latency_ms.items() if k in ("p50", "p99")
        },
        "frames_dropped": result.frames_dropped,
        "injected": result.injected,
    }


def _paper_protocol(result: RunResult, own: str | None) -> dict[str, Any]:
    """Paper 000's Table II protocol (see the module docstring): errors against the
    localization in the running condition's own map."""
    if own is None:
        return {"reference": None, "selected": _stats_json(None), "maps": {}}
    errors = frame_errors(result, reference=own)
    return {
        "reference": own,
        "selected": _stats_json(error_stats(errors[SELECTED])),
        "maps": {
            name: _stats_json(error_stats(errors[name])) for name in result.map_names if name != own
        },
    }


def write_condition_files(result: RunResult, folder: Path) -> dict[str, NDArray[np.float64]]:
    """TUM files (each map, selected, odometry, ground truth; world frame), trace.csv and
    run.log into ``folder``; returns the per-frame errors."""
    folder.mkdir(parents=True, exist_ok=True)
    errors = frame_errors(result)
    frames = result.frames
    write_tum(
        folder / "ground_truth.tum",
        Trajectory.from_poses2d([r.stamp_ns for r in frames], [r.truth for r in frames]),
    )
    sel = [(r.stamp_ns, r.selected_pose) for r in frames if r.selected_pose is not None]
    write_tum(folder / "selected.tum", Trajectory.from_poses2d(*_unzip(sel)))
    odo = [(r.stamp_ns, result.start_pose @ r.odometry) for r in frames if r.odometry is not None]
    write_tum(folder / "odometry.tum", Trajectory.from_poses2d(*_unzip(odo)))
    for name in result.map_names:
        rows: list[tuple[int, Pose2D]] = []
        for r in frames:
            estimate = r.estimates.get(name)
            # at the estimate's own stamp; a late estimate handed over again is written once
            if estimate is None or not estimate.ok or estimate.pose is None:
                continue
            if not rows or estimate.stamp_ns > rows[-1][0]:
                rows.append((estimate.stamp_ns, estimate.pose))
        write_tum(folder / f"{name}.tum", Trajectory.from_poses2d(*_unzip(rows)))
    extra: dict[str, Sequence[float | None]] = {
        "true_x_m": [r.truth.x for r in frames],
        "true_y_m": [r.truth.y for r in frames],
        "true_yaw_rad": [r.truth.yaw for r in frames],
        "changed_region": [float(c) for c in changed_mask(result)],
    }
    extra.update(error_columns(errors))
    write_trace_csv(folder / "trace.csv", [r.trace for r in frames], extra_columns=extra)
    (folder / "run.log").write_text("\n".join(result.log) + "\n", encoding="utf-8")
    return errors


def _unzip(rows: Sequence[tuple[int, Any]]) -> tuple[list[int], list[Any]]:
    return [r[0] for r in rows], [r[1] for r in rows]


def write_report(path: Path, report: Mapping[str, Any]) -> None:
    """Write report.json atomically (NaN written as null)."""
    validate_report(report)
    tmp = path.with_name(path.name + ".tmp")
    text = json.dumps(json_safe(report), indent=2, sort_keys=False)
    tmp.write_text(text + "\n", encoding="utf-8")
    tmp.replace(path)


def _need(data: Mapping[str, Any], key: str, kinds: tuple[type, ...], where: str) -> Any:
    if not isinstance(data, Mapping) or key not in data:
        raise InputError("missing key", source="report.json", field=f"{where}.{key}".lstrip("."))
    value = data[key]
    if not isinstance(value, kinds) or (isinstance(value, bool) and bool not in kinds):
        names = "/".join(k.__name__ for k in kinds)
        raise InputError(
            f"must be {names}, got {type(value).__name__}",
            source="report.json",
            field=f"{where}.{key}".lstrip("."),
        )
    return value


_NUM = (int, float, type(None))


def validate_report(report: Mapping[str, Any]) -> None:
    """Check ``report`` against the documented schema (docs/demo.md); raises
    :class:`InputError` naming the first bad key."""
    if _need(report, "schema", (str,), "") != SCHEMA:
        raise InputError(f"schema must be {SCHEMA!r}", source="report.json", field="schema")
    conditions = _need(report, "conditions", (dict,), "")
    if not conditions:
        raise InputError("no condition", source="report.json", field="conditions")
    for key, entry in conditions.items():
        where = f"conditions.{key}"
        _need(entry, "completed", (bool,), where)
        selected = _need(entry, "selected", (dict,), where)
        for stat in ("max_m", "mean_m", "sd_m"):
            _need(selected, stat, _NUM, f"{where}.selected")
        maps = _need(entry, "maps", (dict,), where)
        if not maps:
            raise InputError("no map", source="report.json", field=f"{where}.maps")
        for name, m in maps.items():
            for stat in ("max_m", "mean_m", "sd_m", "failure_ratio"):
                _need(m, stat, _NUM, f"{where}.maps.{name}")
        path = _need(entry, "path_error", (dict,), where)
        for stat in ("rmse_m", "max_m"):
            _need(path, stat, _NUM, f"{where}.path_error")
        _need(entry, "localization_latency_ms", (dict,), where)
        _need(entry, "frames_dropped", (int,), where)


def _cell(value: float | None) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.2f}"


def print_table_ii(console: Console, report: Mapping[str, Any]) -> None:
    """Table II layout: per condition the selected output and every map (max, mean ± SD), plus
    the failure ratio, the changed-region maximum and the path-following error."""
    table = Table(title="Localization error (paper 000, Table II layout; true ground truth)")
    for header in ("Condition", "Map", "Maximum [m]", "Mean ± SD [m]", "no pose", "max in changed"):
        table.add_column(header, justify="right" if header != "Map" else "left")
    for key, entry in report["conditions"].items():
        sel = entry["selected"]
        first = f"{key}" + ("" if entry["completed"] else " (not completed)")
        stats = _as_stats(sel)
        table.add_row(
            first,
            "selected map",
            *format_stats(stats),
            f"{1.0 - sel['selected_ratio']:.2f}",
            _cell(sel["changed_region_max_m"]),
        )
        for name, m in entry["maps"].items():
            label = name + (" (own)" if name == f"map{key}" else "")
            table.add_row(
                "",
                label,
                *format_stats(_as_stats(m)),
                f"{m['failure_ratio']:.2f}",
                _cell(m["changed_region_max_m"]),
            )
        path = entry["path_error"]
        table.add_row(
            "",
            "path error",
            _cell(path["max_m"]),
            f"RMSE {_cell(path['rmse_m'])}",
            "",
            "",
            end_section=True,
        )
    console.print(table)
    paper = Table(
        title="Paper 000's protocol: error against the localization in the own map "
        "(hides the own map's error)"
    )
    for header in ("Condition", "Map", "Maximum [m]", "Mean ± SD [m]"):
        paper.add_column(header, justify="right" if header != "Map" else "left")
    for key, entry in report["conditions"].items():
        protocol = entry.get("paper_protocol")
        if not protocol or protocol["reference"] is None:
            continue
        paper.add_row(f"{key}", "selected map", *format_stats(_as_stats(protocol["selected"])))
        names = list(protocol["maps"])
        for i, name in enumerate(names):
            paper.add_row(
                "",
                name,
                *format_stats(_as_stats(protocol["maps"][name])),
                end_section=i == len(names) - 1,
            )
    console.print(paper)


def _as_stats(entry: Mapping[str, Any]) -> ErrorStats | None:
    if entry.get("max_m") is None:
        return None
    return ErrorStats(entry["max_m"], entry["mean_m"], entry["sd_m"], int(entry.get("count", 0)))


def goals(report: Mapping[str, Any]) -> dict[str, Any]:
    """The issue's goals, each with the measured figure and whether it was met."""
    conditions = report["conditions"]
    sel_max = [e["selected"]["max_m"] for e in conditions.values()]
    sel_mean = [e["selected"]["mean_m"] for e in conditions.values()]
    path_max = [e["path_error"]["max_m"] for e in conditions.values()]
    hard = {}
    for key, entry in conditions.items():
        worst = [
            m["changed_region_max_m"]
            for name, m in entry["maps"].items()
            if name != f"map{key}" and m["changed_region_max_m"] is not None
        ]
        hard[key] = max(worst) if worst else None

    def ok(values: list[Any], limit: float) -> bool:
        return all(v is not None and v <= limit for v in values)

    lost = {
        key: max(
            (
                m["changed_region_failure_ratio"]
                for name, m in entry["maps"].items()
                if name != f"map{key}" and m["changed_region_failure_ratio"] is not None
            ),
            default=None,
        )
        for key, entry in conditions.items()
    }
    return {
        "selected_max_le_0.25_m": {"values": sel_max, "met": ok(sel_max, 0.25)},
        "selected_mean_le_0.04_m": {"values": sel_mean, "met": ok(sel_mean, 0.04)},
        "mismatched_map_over_1_m_in_changed_region": {
            "values": hard,
            "met": all(v is not None and v > 1.0 for v in hard.values()),
        },
        # not a goal of the issue: how often the worst mismatched map had no pose (LOST) there
        "info_mismatched_map_lost_ratio_in_changed_region": {"values": lost, "met": None},
        "completed_all": {
            "values": [e["completed"] for e in conditions.values()],
            "met": all(e["completed"] for e in conditions.values()),
        },
        "path_error_max_le_0.5_m": {"values": path_max, "met": ok(path_max, 0.5)},
    }


def _figure(value: Any, unit: str) -> str:
    """One measured figure of a goal as text: a number with three decimals and ``unit``, a
    flag as yes/no, a missing figure as ``-``."""
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int | float) and math.isfinite(value):
        return f"{value:.3f}{unit}"
    return "-"


def goal_lines(report: Mapping[str, Any]) -> list[str]:
    """One line per goal of ``report["goals"]`` (rich markup): met / NOT met / info, then the
    figure of each condition, e.g. ``goal selected_max_le_0.25_m: met (cond 1: 0.021 m, ...)``.
    A goal whose name has the word ``m`` (``..._le_0.25_m``, ``..._over_1_m_...``) is in metres."""
    keys = list(report["conditions"])
    lines = []
    for name, goal in report["goals"].items():
        if goal["met"] is None:
            mark = "[dim]info[/dim]"
        else:
            mark = "[green]met[/green]" if goal["met"] else "[red]NOT met[/red]"
        values = goal["values"]
        by_condition = (
            values if isinstance(values, Mapping) else dict(zip(keys, values, strict=True))
        )
        unit = " m" if "m" in name.split("_") else ""
        figures = ", ".join(f"cond {k}: {_figure(v, unit)}" for k, v in by_condition.items())
        lines.append(f"  goal {name}: {mark} ({figures})")
    return lines


def unmet_goals(report: Mapping[str, Any]) -> list[str]:
    """The names of the goals in ``report["goals"]`` that were not met (info lines excluded)."""
    return [name for name, goal in report["goals"].items() if goal["met"] is False]
