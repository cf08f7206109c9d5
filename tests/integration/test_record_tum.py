"""Every trajectory the stack writes is TUM (``timestamp tx ty tz qx qy qz qw``, seconds), so
``evo_ape tum gt.tum est.tum -a`` reads it: checked on the outputs of ``scenario``, ``select``,
``sim record`` and ``odometry`` (``localize`` in test_record_navigate.py), with a parser as
strict as evo's ``file_interface.read_tum_trajectory_file`` (8 numeric columns, no header),
plus stamps strictly increasing and unit quaternions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from robotstack.cli.odometry import odometry
from robotstack.cli.scenario import scenario
from robotstack.cli.select import select
from robotstack.cli.sim import sim
from robotstack.tum import read_tum

pytestmark = pytest.mark.slow  # renders 3 frames and runs four CLIs: ~7 s CPU, longer when busy


def check_tum(path: Path) -> np.ndarray:
    """The file's rows (N, 8) after checking it is strict TUM with at least two poses."""
    lines = [line for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]
    assert len(lines) >= 2, f"{path}: fewer than two poses"
    rows = np.array([[float(v) for v in line.split(" ")] for line in lines])  # evo splits on " "
    assert rows.shape[1] == 8, f"{path}: {rows.shape[1]} columns"
    assert np.isfinite(rows).all(), f"{path}: non-finite values"
    assert (np.diff(rows[:, 0]) > 0).all(), f"{path}: stamps not strictly increasing"
    np.testing.assert_allclose(np.linalg.norm(rows[:, 4:], axis=1), 1.0, atol=1e-6)
    trajectory = read_tum(path)  # and the stack reads its own files back
    np.testing.assert_allclose(trajectory.rows, rows[:, 1:], atol=1e-9)
    return rows


def invoke(command: object, args: list[str]) -> None:
    result = CliRunner().invoke(command, args, catch_exceptions=False)  # type: ignore[arg-type]
    assert result.exit_code == 0, result.output


def test_scenario_and_select_write_tum(tmp_path: Path) -> None:
    scen = tmp_path / "scenario"
    invoke(scenario, ["--laps", "1", "--out", str(scen)])
    names = ["gt", "odom", "map1", "map2", "map3", "map4", "selected"]
    rows = {name: check_tum(scen / f"{name}.tum") for name in names}
    assert len(rows["selected"]) > 100
    out = tmp_path / "select"
    maps = [arg for m in ("map1", "map2") for arg in ("--map", f"{m}={scen / f'{m}.tum'}")]
    invoke(select, ["--odom", str(scen / "odom.tum"), *maps, "--out", str(out)])
    selected = check_tum(out / "selected.tum")
    assert selected[0, 0] >= rows["gt"][0, 0] and selected[-1, 0] <= rows["gt"][-1, 0] + 1.0


def test_sim_record_and_odometry_write_tum(tmp_path: Path) -> None:
    rec = tmp_path / "rec"
    invoke(sim, ["record", str(rec), "--route", "quick", "--fps", "4", "--max-frames", "3"])
    truth = check_tum(rec / "groundtruth.tum")
    recorded_odometry = check_tum(rec / "odometry.tum")
    assert len(truth) == 3 and len(recorded_odometry) > 10
    out = tmp_path / "odometry.tum"
    invoke(odometry, ["--log", str(rec / "can.log"), "--out", str(out)])
    integrated = check_tum(out)
    # the CLI integrates the same frames the recorder did: same end point within a millimetre
    np.testing.assert_allclose(integrated[-1, 1:3], recorded_odometry[-1, 1:3], atol=1e-3)
