"""The findings of issue #20 (selection on real pose streams), each on a small synthetic file."""

from __future__ import annotations

import csv
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

from click.testing import CliRunner

from robotstack.cli.main import cli
from robotstack.geometry import Pose2D
from robotstack.selection.steps import EstimateBuffer, StepPolicy
from robotstack.tum import Trajectory, write_tum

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
            capture_output=True, text=True, timeout=60, check=False,
        )
        assert done.returncode == 2, done.stderr
        assert done.stderr.startswith("error: ") and message in done.stderr, done.stderr
        assert not (tmp_path / "out").exists()
