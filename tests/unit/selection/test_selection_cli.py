"""``robotstack scenario`` and ``robotstack select`` end to end (click runner, temp files)."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from robotstack.cli.main import cli
from robotstack.errors import ConfigError, InputError
from robotstack.tum import read_tum

MAPS = ("map1", "map2", "map3", "map4")


@pytest.fixture(scope="module")
def scenario_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("scenario")
    result = CliRunner().invoke(cli, ["scenario", "--seed", "3", "--laps", "1", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "selected map" in result.output and "Maximum [m]" in result.output
    return out


def select_args(src: Path, out: Path, *extra: str) -> list[str]:
    args = ["select", "--odom", str(src / "odom.tum"), "--out", str(out)]
    for name in MAPS:
        args += ["--map", f"{name}={src / f'{name}.tum'}"]
    return [*args, *extra]


def test_scenario_writes_the_inputs_and_outputs(scenario_dir: Path) -> None:
    for name in ("gt", "odom", *MAPS, "selected"):
        assert len(read_tum(scenario_dir / f"{name}.tum")) > 100
    with (scenario_dir / "trace.csv").open(encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    assert {"selected.error_m", "map1.error_m", "map4.v", "map4.event"} <= set(rows[0])


def test_select_reproduces_the_run_from_files(scenario_dir: Path, tmp_path: Path) -> None:
    result = CliRunner().invoke(
        cli, select_args(scenario_dir, tmp_path, "--gt", str(scenario_dir / "gt.tum"))
    )
    assert result.exit_code == 0, result.output
    assert "Table II" in result.output
    # One step per odometry pose (50 Hz), each selected pose interpolated at its step.
    selected = read_tum(tmp_path / "selected.tum")
    assert len(selected) > 4 * len(read_tum(scenario_dir / "selected.tum"))
    with (tmp_path / "trace.csv").open(encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == len(read_tum(scenario_dir / "odom.tum"))
    share = float(result.output.split("a selected pose over ")[1].split("%")[0]) / 100
    assert share > 0.9


def test_select_flags_and_config_layers(scenario_dir: Path, tmp_path: Path) -> None:
    config = tmp_path / "robot.toml"
    config.write_text("[selector]\nwindow = 0\n", encoding="utf-8")
    result = CliRunner().invoke(cli, select_args(scenario_dir, tmp_path, "--config", str(config)))
    assert isinstance(result.exception, ConfigError)
    assert "robot.toml: selector.window" in str(result.exception)
    result = CliRunner().invoke(
        cli,
        select_args(
            scenario_dir,
            tmp_path,
            "--config",
            str(config),
            "--window",
            "20",
            "--policy",
            "latest",
            "--step-hz",
            "5",
            "--no-bridge-gaps",
            "--start-quorum",
            "1",
            "--force",
        ),
    )
    assert result.exit_code == 0, result.output
    assert "w=20" in result.output
    assert "no bridged gaps, start quorum 1" in " ".join(result.output.split())
    result = CliRunner().invoke(cli, select_args(scenario_dir, tmp_path, "--start-quorum", "0"))
    assert result.exit_code == 2 and "start-quorum" in result.output
    result = CliRunner().invoke(cli, select_args(scenario_dir, tmp_path, "--alpha", "1.5"))
    assert result.exit_code == 2 and "alpha" in result.output


@pytest.mark.parametrize("spec", ["map1", "=x.tum", "map1="])
def test_bad_map_specs_are_usage_errors(spec: str, tmp_path: Path) -> None:
    args = ["select", "--odom", "o.tum", "--map", spec, "--out", str(tmp_path)]
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 2 and "NAME=FILE" in result.output


def test_duplicate_map_names_and_bad_files_are_named(scenario_dir: Path, tmp_path: Path) -> None:
    m1 = str(scenario_dir / "map1.tum")
    args = ["select", "--odom", str(scenario_dir / "odom.tum"), "--out", str(tmp_path)]
    result = CliRunner().invoke(cli, [*args, "--map", f"a={m1}", "--map", f"a={m1}"])
    assert result.exit_code == 2 and "given twice" in result.output
    bad = tmp_path / "bad.tum"
    bad.write_text("1.0 0 0 0 0 0 0 1\n0.5 0 0 0 0 0 0 1\n", encoding="utf-8")
    result = CliRunner().invoke(cli, [*args, "--map", f"a={m1}", "--map", f"b={bad}"])
    assert isinstance(result.exception, InputError)
    assert "bad.tum:2" in str(result.exception)
    nan = tmp_path / "nan.tum"
    nan.write_text("1.0 nan 0 0 0 0 0 1\n", encoding="utf-8")
    result = CliRunner().invoke(cli, [*args, "--map", f"a={nan}"])
    assert isinstance(result.exception, InputError) and "nan.tum:1" in str(result.exception)


def test_map_named_selected_is_rejected_with_ground_truth(
    scenario_dir: Path, tmp_path: Path
) -> None:
    args = ["select", "--odom", str(scenario_dir / "odom.tum"), "--out", str(tmp_path)]
    args += ["--map", f"selected={scenario_dir / 'map1.tum'}", "--gt", str(scenario_dir / "gt.tum")]
    result = CliRunner().invoke(cli, args)
    assert isinstance(result.exception, InputError) and "may not be named" in str(result.exception)


def test_errors_become_one_line_and_exit_status_2(tmp_path: Path) -> None:
    missing = tmp_path / "none.tum"
    command = [sys.executable, "-m", "robotstack", "select", "--odom", str(missing)]
    command += ["--map", f"a={missing}", "--out", str(tmp_path)]
    done = subprocess.run(command, capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 2
    assert done.stderr.startswith("error: ") and "none.tum" in done.stderr


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    command = [sys.executable, "-m", "robotstack", *args]
    return subprocess.run(command, capture_output=True, text=True, timeout=120, check=False)


def test_outputs_are_refused_unless_forced_and_never_half_written(
    scenario_dir: Path, tmp_path: Path
) -> None:
    out = tmp_path / "out"
    done = run_cli(*select_args(scenario_dir, out)[:], "--window", "20")
    assert done.returncode == 0, done.stderr
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    done = run_cli(*select_args(scenario_dir, out), "--window", "20")
    assert done.returncode == 2 and done.stderr.startswith("error: ")
    assert "selected.tum: exists; pass --force" in done.stderr
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    # trace.csv is a directory: one error line, selected.tum untouched, nothing left behind.
    (out / "trace.csv").unlink()
    (out / "trace.csv").mkdir()
    done = run_cli(*select_args(scenario_dir, out), "--window", "20", "--force")
    assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr
    assert "trace.csv: is a directory" in done.stderr and "Traceback" not in done.stderr
    assert (out / "selected.tum").read_bytes() == before["selected.tum"]
    assert sorted(p.name for p in out.iterdir()) == ["selected.tum", "trace.csv"]
    (out / "trace.csv").rmdir()
    done = run_cli(*select_args(scenario_dir, out), "--window", "30", "--force")
    assert done.returncode == 0, done.stderr
    assert sorted(p.name for p in out.iterdir()) == ["selected.tum", "trace.csv"]
    assert (out / "selected.tum").read_bytes() != before["selected.tum"]


def test_bad_input_writes_nothing(scenario_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    bad = tmp_path / "bad.tum"
    bad.write_text("1.0 0 0 0 0 0 0 1\n0.5 0 0 0 0 0 0 1\n", encoding="utf-8")
    done = run_cli(*select_args(scenario_dir, out), "--gt", str(bad))
    assert done.returncode == 2 and "bad.tum:2" in done.stderr
    assert not out.exists()


def test_an_out_that_is_a_file_is_a_usage_error(scenario_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.write_text("keep me\n", encoding="utf-8")
    done = run_cli(*select_args(scenario_dir, out))
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert "Invalid value for '--out'" in done.stderr and "is a file" in done.stderr
    assert out.read_text(encoding="utf-8") == "keep me\n"
