"""The demo on a short simulated route through the changed region (the window side): maps 1-4
built under conditions 1-4, one closed-loop drive under condition 3 (night, blinds open) with all
four maps, wheel odometry on the Joy Unit simulator over virtual CAN, and the selector.

Checks, from the files the run writes (not from the report's own verdicts): the drive reaches
the goal; at every step in the changed region where a map was selected it is the running
condition's own map or one whose true error there is below 0.1 m; report.json validates against
the documented schema and agrees with trace.csv. Everything is cached under tmp_path."""

from __future__ import annotations

import csv
import json
import math
import re
from pathlib import Path

import pytest
from mcap.reader import make_reader

from robotstack.errors import InputError
from robotstack.runtime.demo.report import SCHEMA, validate_report
from robotstack.runtime.demo.runner import run_demo
from robotstack.runtime.demo.settings import CHANGED_REGION_MIN_Y_M, quick

RUNNING = 3


@pytest.fixture(scope="module")
def short_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, object]]:
    root = tmp_path_factory.mktemp("demo")
    # 4.5 m along the quick route is y = 8 m, inside the changed region; 5 m from there round
    # the corner onto the window leg.
    settings = quick().replace(start_m=4.5, limit_m=5.0, drives=(RUNNING,))
    report = run_demo(
        settings,
        out_dir=root / "out",
        cache_dir=root / "cache",
        workers=1,
        record=root / "run.mcap",
    )
    return root, report


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_selected_map_in_changed_region_is_right(short_run: tuple[Path, dict[str, object]]) -> None:
    root, _ = short_run
    own = f"map{RUNNING}"
    with (root / "out" / f"cond{RUNNING}" / "trace.csv").open(encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    judged = 0
    for row in rows:
        if float(row["true_y_m"]) < CHANGED_REGION_MIN_Y_M or not row["selected"]:
            continue
        judged += 1
        chosen = row["selected"]
        error = float(row[f"{chosen}.error_m"])
        assert chosen == own or error < 0.1, (row["step"], chosen, error)
    # the drive spends most of its steps in the changed region, after a 5 s warm-up
    assert judged >= 20, judged


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_run_completes_and_report_validates(short_run: tuple[Path, dict[str, object]]) -> None:
    root, _ = short_run
    data = json.loads((root / "out" / "report.json").read_text(encoding="utf-8"))
    validate_report(data)
    assert data["schema"] == SCHEMA
    entry = data["conditions"][str(RUNNING)]
    assert entry["completed"] is True, entry["end_reason"]
    assert set(entry["maps"]) == {"map1", "map2", "map3", "map4"}
    assert entry["path_error"]["max_m"] < 0.5
    # the report agrees with the trace it was computed from
    with (root / "out" / f"cond{RUNNING}" / "trace.csv").open(encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    own_errors = [float(r[f"map{RUNNING}.error_m"]) for r in rows if r[f"map{RUNNING}.error_m"]]
    assert math.isclose(entry["maps"][f"map{RUNNING}"]["max_m"], max(own_errors), rel_tol=1e-6)
    assert entry["steps"] == len(rows)
    folder = root / "out" / f"cond{RUNNING}"
    for name in ("fig4.png", "fig5.png", "ground_truth.tum", "selected.tum", "odometry.tum"):
        assert (folder / name).stat().st_size > 0, name
    # maps were cached under tmp_path, nowhere else
    assert len(list((root / "cache").glob("*.map"))) == 4
    # a second run reuses the cached maps
    again = run_demo(
        quick().replace(start_m=4.5, limit_m=5.0, drives=(RUNNING,), conditions=(1, 2, 3, 4)),
        out_dir=root / "out2",
        cache_dir=root / "cache",
        workers=1,
    )
    assert all(not m["built"] for m in again["maps"].values())


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_recording_holds_the_drive(short_run: tuple[Path, dict[str, object]]) -> None:
    root, report = short_run
    with (root / "run.mcap").open("rb") as handle:
        summary = make_reader(handle).get_summary()
    assert summary is not None and summary.statistics is not None
    counts = {
        channel.topic: summary.statistics.channel_message_counts.get(channel_id, 0)
        for channel_id, channel in summary.channels.items()
    }
    entry = report["conditions"][str(RUNNING)]  # type: ignore[index]
    assert counts["/selection"] == entry["steps"]
    assert counts["/cmd/smoothed"] == entry["control_cycles"]
    assert counts["/can/frames"] > entry["control_cycles"]  # commands out + feedback in


def test_report_schema_names_the_bad_key() -> None:
    good = {
        "schema": SCHEMA,
        "conditions": {
            "1": {
                "completed": True,
                "selected": {"max_m": 0.1, "mean_m": 0.02, "sd_m": 0.01},
                "maps": {"map1": {"max_m": 0.1, "mean_m": 0.02, "sd_m": 0.01, "failure_ratio": 0}},
                "path_error": {"rmse_m": 0.05, "max_m": 0.1},
                "localization_latency_ms": {"p50": 0.0, "p99": 0.0},
                "frames_dropped": 0,
            }
        },
    }
    validate_report(good)
    bad = json.loads(json.dumps(good))
    bad["conditions"]["1"]["frames_dropped"] = None
    with pytest.raises(InputError, match=re.escape("conditions.1.frames_dropped")):
        validate_report(bad)
    bad = json.loads(json.dumps(good))
    del bad["conditions"]["1"]["maps"]["map1"]["failure_ratio"]
    with pytest.raises(InputError, match=re.escape("conditions.1.maps.map1.failure_ratio")):
        validate_report(bad)
    bad = json.loads(json.dumps(good))
    bad["conditions"]["1"]["completed"] = "yes"
    with pytest.raises(InputError, match=re.escape("conditions.1.completed")):
        validate_report(bad)
