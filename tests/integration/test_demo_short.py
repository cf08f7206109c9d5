"""The demo on a short simulated route through the changed region (the window side): maps 1-4
built under conditions 1-4, one closed-loop drive under condition 3 (night, blinds open) with all
four maps, wheel odometry on the Joy Unit simulator over virtual CAN, and the selector.

Checks, from the files the run writes (not from the report's own verdicts): the drive reaches
the goal; at every step in the changed region where a map was selected it is the running
condition's own map or one whose true error there is below 0.1 m; report.json validates against
the documented schema and agrees with trace.csv. Everything is cached under tmp_path."""

from __future__ import annotations

import csv
import itertools
import json
import math
import re
import threading
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from robotstack.drivers.joyunit.realtime import set_fifo_priority
from robotstack.errors import ConfigError, InputError
from robotstack.runtime.demo.report import SCHEMA, validate_report
from robotstack.runtime.demo.runner import run_demo
from robotstack.runtime.demo.settings import CHANGED_REGION_MIN_Y_M, quick

RUNNING = 3
#: The surveyed maps: the 5 m segment lies wholly in the changed region, and whether the slam
#: night maps register to map 1 there is not measured (on the whole quick route their
#: alignment rests on the unchanged part, docs/demo.md); posed maps keep the test on the drive.
MAPPER = "posed"


@pytest.fixture(scope="module")
def demo_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The module's folder: every run shares its map cache ``cache``."""
    return tmp_path_factory.mktemp("demo")


@pytest.fixture(scope="module")
def short_run(demo_root: Path) -> tuple[Path, dict[str, object]]:
    root = demo_root
    # 4.5 m along the quick route is y = 8 m, inside the changed region; 5 m from there round
    # the corner onto the window leg.
    settings = quick().replace(mapper=MAPPER, start_m=4.5, limit_m=5.0, drives=(RUNNING,))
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
        quick().replace(
            mapper=MAPPER, start_m=4.5, limit_m=5.0, drives=(RUNNING,), conditions=(1, 2, 3, 4)
        ),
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
    # as Foxglove reads it: CRCs valid, dated, no message below the one before it, the scene
    with (root / "run.mcap").open("rb") as handle:
        reader = make_reader(handle, validate_crcs=True)
        rows = [(c.topic, m.log_time) for _, c, m in reader.iter_messages(log_time_order=False)]
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    log_times = [t for _, t in rows]
    assert log_times == sorted(log_times)
    assert log_times[0] >= int(metadata["time"]["wall_start_ns"]) > 1_600_000_000 * 10**9
    scene = {"/tf_static", "/scene", "/camera/left/calibration", "/map/map1/keyframes"}
    assert scene <= set(counts) and all(counts[topic] >= 1 for topic in scene)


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


def _gap_run(root: Path, on_empty: str) -> tuple[dict[str, Any], list[dict[str, str]]]:
    """The short drive with injected gaps and ``on_empty``: its report entry and trace rows."""
    settings = quick().replace(
        mapper=MAPPER,
        start_m=4.5,
        limit_m=5.0,
        drives=(RUNNING,),
        inject_gaps=True,
        selector_on_empty=on_empty,
    )
    out = root / f"gaps-{on_empty}"
    report = run_demo(settings, out_dir=out, cache_dir=root / "cache", workers=1)
    with (out / f"cond{RUNNING}" / "trace.csv").open(encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    entry: dict[str, Any] = report["conditions"][str(RUNNING)]
    return entry, rows


def _first_empty_after_selection(rows: list[dict[str, str]]) -> int:
    """Index of the first ``no_valid_map`` step after a step that selected a map."""
    seen = False
    for i, row in enumerate(rows):
        seen = seen or row["status"] == "selected"
        if seen and row["status"] == "no_valid_map":
            return i
    raise AssertionError("the valid set never ran empty after a selection")


def _moved_m(rows: list[dict[str, str]], i: int) -> float:
    """True distance driven between steps ``i - 1`` and ``i``."""
    a, b = rows[i - 1], rows[i]
    return math.hypot(
        float(b["true_x_m"]) - float(a["true_x_m"]), float(b["true_y_m"]) - float(a["true_y_m"])
    )


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_injected_gaps_stop_the_chair_and_it_resumes(demo_root: Path) -> None:
    entry, rows = _gap_run(demo_root, "reinit")
    assert entry["completed"] is True, entry["end_reason"]
    injected = entry["injected"]
    assert injected["common_steps"] >= 2
    maps = [f"map{m}" for m in (1, 2, 3, 4)]
    # the injected estimates reach the selector and its trace names them
    lost_events = [r for r in rows for m in maps if "injected LOST stretch" in r[f"{m}.event"]]
    assert lost_events
    # a late estimate beyond max_age_s (within max_gap_s) is late at its step: not compared, its
    # window kept; one within max_age_s is used (brought to the step's stamp) and shows its age
    counts = injected["maps"]
    for m in maps:
        late = sum(r[f"{m}.input"] == "late" for r in rows)
        aged = sum(r[f"{m}.input"] == "ok" and float(r[f"{m}.age_s"]) > 0 for r in rows)
        assert (late, aged) == (counts[m]["late_beyond_steps"], counts[m]["late_within_steps"])
    assert sum(c["late_beyond_steps"] + c["late_within_steps"] for c in counts.values()) > 0
    # the valid set runs empty: nothing is selected and the chair brakes (the selection's age
    # limit stops it); maps back from a short gap near their carried poses keep their windows
    # (bridge_gaps), so the selector selects again within about a second, before the chair has
    # come to rest, and it drives on
    empty = _first_empty_after_selection(rows)
    back = next(i for i in range(empty, len(rows)) if rows[i]["status"] == "selected")
    assert all(rows[i]["selected"] == "" for i in range(empty, back))
    assert _moved_m(rows, back) < 0.6 * _moved_m(rows, empty)
    assert max(_moved_m(rows, i) for i in range(back + 1, len(rows))) > 0.05
    # every change of a map's state in the selector has its reason in the trace
    for m in maps:
        for prev, row in itertools.pairwise(rows):
            changed = (prev[f"{m}.valid"], prev[f"{m}.pending"]) != (
                row[f"{m}.valid"],
                row[f"{m}.pending"],
            )
            if changed:
                assert row[f"{m}.event"], (row["step"], m)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_injected_gaps_with_hold_stop_the_chair_for_good(demo_root: Path) -> None:
    entry, rows = _gap_run(demo_root, "hold")
    assert entry["completed"] is False
    assert "no progress" in entry["end_reason"]
    empty = _first_empty_after_selection(rows)
    assert all(r["status"] != "selected" for r in rows[empty:])
    assert any("hold" in r[f"map{m}.event"] for r in rows[empty:] for m in (1, 2, 3, 4))


#: The realtime drives: a day and a night condition, on the short route of ``short_run``.
REALTIME_DRIVES = (1, RUNNING)


def _fifo_priority() -> int | None:
    """10 where this process may run threads SCHED_FIFO (root or CAP_SYS_NICE), else ``None``
    (the realtime drive then gets only the CPU the machine leaves it)."""
    allowed: list[bool] = []

    def probe() -> None:
        try:
            set_fifo_priority(1)
        except ConfigError:
            allowed.append(False)
        else:
            allowed.append(True)

    thread = threading.Thread(target=probe)
    thread.start()
    thread.join()
    return 10 if allowed[0] else None


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_realtime_drives_complete_and_report_latency_and_drops(
    demo_root: Path, short_run: tuple[Path, dict[str, object]]
) -> None:
    """``robotstack demo --realtime`` on the short route (the maps of ``short_run``): the drives
    run through the runtime's threads on the real clock. Checked: what does not depend on how
    fast this machine is."""
    settings = quick().replace(mapper=MAPPER, start_m=4.5, limit_m=5.0, drives=REALTIME_DRIVES)
    out = demo_root / "realtime"
    report = run_demo(
        settings,
        out_dir=out,
        cache_dir=demo_root / "cache",
        workers=1,
        realtime=True,
        realtime_priority=_fifo_priority(),
    )
    written = json.loads((out / "report.json").read_text(encoding="utf-8"))
    validate_report(written)
    assert written["mode"] == "realtime"
    assert sorted(written["conditions"]) == [str(c) for c in REALTIME_DRIVES]
    for condition, entry in written["conditions"].items():
        assert entry["completed"] is True, (condition, entry["end_reason"])
        latency = entry["localization_latency_ms"]
        assert set(latency) == {"p50", "p99"}, condition
        assert all(math.isfinite(v) for v in latency.values()), latency
        # rendering and localizing a frame take time on the real clock
        assert 0.0 < latency["p50"] <= latency["p99"], latency
        assert isinstance(entry["frames_dropped"], int) and entry["frames_dropped"] >= 0
        assert settings.window < entry["steps"], entry["steps"]  # a selection needs w + 1
    # the camera renders at most one frame per period: the frames localized (selector steps)
    # and dropped cannot exceed what the drives' wall time allows
    frames = sum(e["steps"] + e["frames_dropped"] for e in written["conditions"].values())
    frames_possible = math.ceil(written["timing"]["drives_s"] * settings.camera_hz)
    assert frames <= frames_possible + len(REALTIME_DRIVES), (frames, frames_possible)
    assert report["conditions"] == written["conditions"]
    # the stepped drive localizes in zero simulated time and drops nothing
    _, stepped = short_run
    entry = stepped["conditions"][str(RUNNING)]  # type: ignore[index]
    assert entry["localization_latency_ms"] == {"p50": 0.0, "p99": 0.0}
    assert entry["frames_dropped"] == 0
