"""The per-step trace and its CSV export."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from selection_helpers import Driver, path_pose, stamp

from robotstack.errors import InputError
from robotstack.estimate import PoseEstimate, Status
from robotstack.geometry import Pose2D
from robotstack.selection import SelectorParams, write_trace_csv
from robotstack.selection.trace import MAP_COLUMNS, STEP_COLUMNS


def test_csv_has_one_row_per_step_with_every_map_column(tmp_path: Path) -> None:
    driver = Driver(("a", "b"), SelectorParams(window=3))
    driver.run(5)
    driver.step({"b": Pose2D(1.0, 1.0, 0.0) @ path_pose(driver.k)})
    path = tmp_path / "trace.csv"
    errors = [0.1 * k for k in range(len(driver.results))]
    write_trace_csv(path, [r.trace for r in driver.results], extra_columns={"a.error_m": errors})
    with path.open(encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 6
    assert list(rows[0]) == [
        *STEP_COLUMNS,
        *(f"{m}.{c}" for m in ("a", "b") for c in MAP_COLUMNS),
        "a.error_m",
    ]
    assert rows[0]["status"] == "warming_up" and rows[0]["a.v"] == ""
    assert rows[4]["status"] == "selected" and float(rows[4]["a.v"]) >= 0.0
    assert rows[5]["b.valid"] == "0" and rows[5]["b.event"].startswith("alg1:")
    assert rows[5]["valid_set"] == "a"
    assert float(rows[5]["a.error_m"]) == pytest.approx(0.5)


def test_extra_columns_must_cover_every_step(tmp_path: Path) -> None:
    driver = Driver(("a",), SelectorParams(window=3))
    driver.run(2)
    with pytest.raises(InputError, match="1 values for 2 steps"):
        write_trace_csv(
            tmp_path / "t.csv", [r.trace for r in driver.results], extra_columns={"x": [0.0]}
        )
    assert not (tmp_path / "t.csv").exists()


def test_fig4_plot_is_written(tmp_path: Path) -> None:
    from robotstack.selection.plot import plot_fig4

    driver = Driver(("a", "b"), SelectorParams(window=3))
    driver.run(6)
    path = tmp_path / "fig4.png"
    traces = [r.trace for r in driver.results]
    plot_fig4(path, traces, {"a": np.zeros(6), "b": np.ones(6)})
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_trace_rebuilds_what_the_selector_saw(tmp_path: Path) -> None:
    driver = Driver(("a", "b"), SelectorParams(window=3, max_age_s=0.15))
    driver.run(2)
    late = PoseEstimate(stamp(driver.k) - 50_000_000, "b", "b", Status.OK, path_pose(driver.k))
    records = [driver.step({"b": late}).trace, *(r.trace for r in driver.run(3))]
    write_trace_csv(tmp_path / "t.csv", records)
    with (tmp_path / "t.csv").open(encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    assert rows[0]["b.age_s"] == "0.05" and rows[0]["a.age_s"] == "0"
    assert rows[0]["status"] == "warming_up" and rows[0]["a.pending"] == "1"
    assert float(rows[0]["a.x"]) == pytest.approx(path_pose(2).x)
    assert rows[0]["odom_x"] != "" and rows[0]["odom_age_s"] == "0"
    assert rows[-1]["status"] == "selected"
    assert rows[-1]["selected_stamp_s"] == f"{stamp(driver.k - 1) / 1e9:.9f}"
