"""``robotstack demo --record`` under the output rule: an existing recording is refused unless
--force before anything runs, a drive records under a temporary name renamed into place only
when it ran to its end, and a drive that fails keeps the user's file as it was."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner

from robotstack.cli.main import cli
from robotstack.runtime.demo import runner
from robotstack.runtime.demo.settings import quick


def test_an_existing_recording_is_refused_before_anything_runs(tmp_path: Path) -> None:
    record = tmp_path / "run.mcap"
    record.write_bytes(b"precious")
    out = tmp_path / "out"
    result = CliRunner().invoke(
        cli,
        [
            "demo",
            "--quick",
            "--conditions",
            "3",
            "--record",
            str(record),
            "--out",
            str(out),
            "--cache",
            str(tmp_path / "cache"),
        ],
    )
    assert result.exit_code == 2, result.output
    assert "--record (cond 3)" in result.output and "--force" in result.output
    assert record.read_bytes() == b"precious"
    assert not out.exists() and not (tmp_path / "cache").exists()


def test_each_condition_file_is_checked(tmp_path: Path) -> None:
    (tmp_path / "run-cond2.mcap").write_bytes(b"precious")
    result = CliRunner().invoke(
        cli,
        [
            "demo",
            "--quick",
            "--conditions",
            "1,2",
            "--record",
            str(tmp_path / "run.mcap"),
            "--out",
            str(tmp_path / "out"),
            "--cache",
            str(tmp_path / "cache"),
        ],
    )
    assert result.exit_code == 2 and "--record (cond 2)" in result.output, result.output


def test_a_drive_that_fails_keeps_the_users_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    record = tmp_path / "run.mcap"
    record.write_bytes(b"precious")
    staged: list[Path] = []

    def failing_drive(*args: Any, record_path: Path, **kwargs: Any) -> Any:
        staged.append(record_path)
        record_path.write_bytes(b"partial recording")
        raise RuntimeError("the drive failed")

    monkeypatch.setattr(runner, "run_condition", failing_drive)
    with pytest.raises(RuntimeError):
        runner.drive_task(quick(), 3, {"map1": "x.map"}, str(tmp_path), str(record), force=True)
    assert staged[0] != record and staged[0].parent == tmp_path and staged[0].suffix == ".mcap"
    assert record.read_bytes() == b"precious" and not staged[0].exists()


def test_a_drive_that_ran_to_its_end_replaces_the_file_only_when_forced(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    record = tmp_path / "run.mcap"
    record.write_bytes(b"precious")
    monkeypatch.setattr(
        runner, "run_condition", lambda *a, record_path, **k: record_path.write_bytes(b"new")
    )
    monkeypatch.setattr(runner, "write_condition_files", lambda result, folder: {})
    monkeypatch.setattr(runner, "write_fig4", lambda *a: None)
    monkeypatch.setattr(runner, "write_fig5", lambda *a: None)
    monkeypatch.setattr(runner, "condition_summary", lambda result: {})
    with pytest.raises(Exception, match="--force"):
        runner.drive_task(quick(), 3, {"map1": "x.map"}, str(tmp_path), str(record))
    assert record.read_bytes() == b"precious"
    (tmp_path / "cond3").mkdir()
    runner.drive_task(quick(), 3, {"map1": "x.map"}, str(tmp_path), str(record), force=True)
    assert record.read_bytes() == b"new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cond3", "run.mcap"]
