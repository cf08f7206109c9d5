"""The findings of issue #20 (selection on real pose streams), each on a small synthetic file."""

from __future__ import annotations

import csv
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from robotstack.cli.main import cli
from robotstack.errors import InputError
from robotstack.geometry import Pose2D
from robotstack.selection.steps import EstimateBuffer, StepPolicy
from robotstack.tum import Trajectory, read_tum, write_tum

MS = 1_000_000


def straight(stamps_s: Sequence[float], *, speed: float = 1.0, y: float = 0.0) -> Trajectory:
    """Poses along +x at ``speed`` m/s, stamped at ``stamps_s`` (s)."""
    stamps = [round(s * 1e9) for s in stamps_s]
    return Trajectory.from_poses2d(stamps, [Pose2D(speed * (s - 100.0), y, 0.0) for s in stamps_s])


def rate(start_s: float, end_s: float, hz: float) -> list[float]:
    """Stamps (s) at ``hz`` from ``start_s`` to ``end_s`` inclusive."""
    n = round((end_s - start_s) * hz)
    return [start_s + k / hz for k in range(n + 1)]


def write(folder: Path, **trajectories: Trajectory) -> dict[str, Path]:
    paths = {}
    for name, trajectory in trajectories.items():
        paths[name] = folder / f"{name}.tum"
        write_tum(paths[name], trajectory)
    return paths


def run_select(paths: dict[str, Path], out: Path, *extra: str) -> tuple[int, str]:
    args = ["select", "--odom", str(paths.pop("odom")), "--out", str(out)]
    for name, path in paths.items():
        args += ["--map", f"{name}={path}"]
    result = CliRunner().invoke(cli, [*args, *extra])
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        raise result.exception
    return result.exit_code, result.output


def test_finding1_a_gap_neither_crashes_nor_interpolates_across_it(tmp_path: Path) -> None:
    gap = [100.0, 100.1, 100.2, *rate(100.55, 110.05, 10.0)]
    paths = write(
        tmp_path,
        odom=straight(rate(100.0, 110.0, 20.0)),
        a=straight(rate(100.0, 110.0, 10.0)),
        b=straight(gap),
    )
    code, output = run_select(paths, tmp_path / "out", "--window", "10")
    assert code == 0, output
    buffer = EstimateBuffer.from_trajectory(straight(gap), source="b", frame="b")
    max_age = 200 * MS
    # Inside the gap the newest pose (stamped 100.2 s) comes back, never an invented one.
    for step_s in (100.3, 100.4, 100.5):
        sampled = buffer.sample(round(step_s * 1e9), StepPolicy.INTERPOLATE, max_age)
        assert sampled is not None and sampled.stamp_ns == round(100.2 * 1e9)


def trace_rows(out: Path) -> list[dict[str, str]]:
    with (out / "trace.csv").open(encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


def test_finding2_steps_come_from_the_odometry_over_its_whole_span(tmp_path: Path) -> None:
    paths = write(
        tmp_path,
        odom=straight(rate(100.0, 130.0, 20.0)),
        a=straight([100.0, 100.1, 100.2, *rate(110.0, 130.0, 10.0)]),
        short=straight(rate(100.0, 101.0, 10.0)),
    )
    for extra in ((), ("--step-hz", "10")):
        out = tmp_path / f"out{len(extra)}"
        code, output = run_select(dict(paths), out, "--window", "10", *extra)
        assert code == 0, output
        rows = trace_rows(out)
        stamps = [int(r["stamp_ns"]) for r in rows]
        assert stamps[0] == round(100.0 * 1e9) and stamps[-1] == round(130.0 * 1e9)
        assert len(rows) == (601 if not extra else 301)
        # The first map's gap (100.2 s to 110 s) still has steps; they report it missing.
        inside = [r for r in rows if 105e9 <= int(r["stamp_ns"]) <= 106e9]
        assert inside and all(r["a.input"] == "stale" for r in inside)


def test_finding2_empty_odometry_and_a_runaway_step_rate_are_errors(tmp_path: Path) -> None:
    paths = write(tmp_path, odom=straight(rate(100.0, 120.0, 20.0)), a=straight(rate(100, 120, 10)))
    empty = tmp_path / "empty.tum"
    empty.write_text("# no poses\n", encoding="utf-8")
    args = ["select", "--map", f"a={paths['a']}", "--out", str(tmp_path / "out")]
    for odom, extra, message in (
        (empty, (), "empty.tum: the odometry has no poses"),
        (paths["odom"], ("--step-hz", "1e6"), "odom.tum: --step-hz: 20000001 steps"),
    ):
        done = subprocess.run(
            [sys.executable, "-m", "robotstack", *args, "--odom", str(odom), *extra],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
        assert done.returncode == 2, done.stderr
        assert done.stderr.startswith("error: ") and message in done.stderr, done.stderr
        assert not (tmp_path / "out").exists()


def test_finding3_one_late_frame_does_not_empty_the_valid_set_for_good(tmp_path: Path) -> None:
    # The only map misses one frame (0.3 s old at 100.5 s, against 0.2 s): it is missing at
    # that step, and the selector re-initializes instead of holding until a reset.
    stamps = [
        s for s in rate(100.0, 110.0, 10.0) if abs(s - 100.3) > 1e-6 and abs(s - 100.4) > 1e-6
    ]
    stamps = [s for s in stamps if not 104.95 < s < 105.25]
    paths = write(tmp_path, odom=straight(rate(100.0, 110.0, 20.0)), a=straight(stamps))
    code, output = run_select(dict(paths), tmp_path / "reinit", "--window", "10")
    assert code == 0, output
    rows = trace_rows(tmp_path / "reinit")
    assert rows[-1]["status"] == "selected"
    events = [r["a.event"] for r in rows if r["a.event"]]
    assert any(e.startswith("stale: pose") for e in events)
    assert any("; reinit:" in e for e in events)
    code, output = run_select(
        dict(paths), tmp_path / "hold", "--window", "10", "--on-empty", "hold"
    )
    assert code == 0, output
    assert trace_rows(tmp_path / "hold")[-1]["status"] == "no_valid_map"


def test_finding5_latest_writes_own_stamps_and_compares_maps_at_one_time(tmp_path: Path) -> None:
    # Two right maps, at 10 Hz but 50 ms apart, on a robot at 1 m/s: their poses at their own
    # stamps differ by 0.05 m per 50 ms, and at one time by nothing.
    a_stamps = rate(100.0, 120.0, 10.0)
    b_stamps = [s + 0.05 for s in a_stamps[:-1]]
    paths = write(
        tmp_path,
        odom=straight(rate(100.0, 120.0, 20.0)),
        a=straight(a_stamps),
        b=straight(b_stamps),
    )
    code, output = run_select(dict(paths), tmp_path / "out", "--window", "10", "--policy", "latest")
    assert code == 0, output
    rows = trace_rows(tmp_path / "out")
    steady = [r for r in rows if r["status"] == "selected"]
    assert len(steady) > 0.9 * len(rows)
    for row in steady:
        x_a, x_b = float(row["a.x"]), float(row["b.x"])
        assert abs(x_a - x_b) < 1e-6  # compared at the odometry's stamp
        assert abs(x_a - (int(row["stamp_ns"]) / 1e9 - 100.0)) < 1e-6
    selected = read_tum(tmp_path / "out" / "selected.tum")
    own = {round(s * 1e9) for s in a_stamps} | {round(s * 1e9) for s in b_stamps}
    assert set(selected.stamps_ns.tolist()) <= own  # each selected estimate with its own stamp
    assert any(float(r["a.age_s"]) > 0.04 for r in steady)


def test_finding8_select_reads_headers_index_columns_and_any_decimals(tmp_path: Path) -> None:
    odom = straight(rate(100.0, 110.0, 20.0))
    write_tum(tmp_path / "plain.tum", odom)
    lines = (tmp_path / "plain.tum").read_text(encoding="utf-8").splitlines()
    header = "timestamp tx ty tz qx qy qz qw\n"
    (tmp_path / "header.tum").write_text(header + "\n".join(lines) + "\n", encoding="utf-8")
    indexed = [f"{k} {line}" for k, line in enumerate(lines)]
    (tmp_path / "index.tum").write_text("\n".join(indexed) + "\n", encoding="utf-8")
    # Stamps written with 2, 3 and 12 decimals.
    varied = []
    for k, line in enumerate(lines):
        stamp_text, rest = line.split(" ", 1)
        decimals = (2, 3, 12)[k % 3]
        varied.append(f"{float(stamp_text):.{decimals}f} {rest}")
    (tmp_path / "varied.tum").write_text("\n".join(varied) + "\n", encoding="utf-8")
    for name in ("header", "index", "varied"):
        trajectory = read_tum(tmp_path / f"{name}.tum")
        assert trajectory.stamps_ns.tolist() == odom.stamps_ns.tolist()
        assert np.allclose(trajectory.rows, odom.rows, atol=1e-8)
    paths = {"odom": tmp_path / "index.tum", "a": tmp_path / "header.tum"}
    code, output = run_select(paths, tmp_path / "out", "--window", "10")
    assert code == 0, output
    # A bad line is still named by file and line; a header is only the first line.
    for text, message in (
        (header + lines[0] + "\nx 1 2 3 0 0 0 0 1\n", "bad.tum:3: index: a 9-column line"),
        (header + lines[0] + "\n" + header, "bad.tum:3: timestamp: not a number"),
    ):
        (tmp_path / "bad.tum").write_text(text, encoding="utf-8")
        with pytest.raises(InputError) as caught:
            read_tum(tmp_path / "bad.tum")
        assert message in str(caught.value)
