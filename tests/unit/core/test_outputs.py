"""Outputs refuse existing files unless forced and appear only when writing succeeded."""

from __future__ import annotations

from pathlib import Path

import click
import pytest

from robotstack.cli.outputs import check_outputs as cli_check_outputs
from robotstack.errors import ConfigError
from robotstack.outputs import (
    OutputError,
    atomic_output,
    atomic_outputs,
    check_output,
    check_outputs,
    write_outputs,
)


def test_existing_file_is_refused_unless_forced(tmp_path: Path) -> None:
    target = tmp_path / "out.tum"
    target.write_text("keep me")
    with pytest.raises(ConfigError, match="exists; pass --force"):
        check_output(target, force=False)
    with atomic_output(target, force=True) as temporary:
        temporary.write_text("new")
    assert target.read_text() == "new"
    assert [p.name for p in tmp_path.iterdir()] == ["out.tum"]


def test_failure_leaves_the_target_untouched(tmp_path: Path) -> None:
    target = tmp_path / "out.tum"
    target.write_text("keep me")
    with pytest.raises(RuntimeError), atomic_output(target, force=True) as temporary:
        assert temporary.parent == tmp_path and temporary.suffix == ".tum"
        temporary.write_text("half")
        raise RuntimeError("input broke")
    assert target.read_text() == "keep me"
    assert [p.name for p in tmp_path.iterdir()] == ["out.tum"]


def test_unwritable_places_are_named(tmp_path: Path) -> None:
    regular = tmp_path / "file"
    regular.write_text("")
    with pytest.raises(ConfigError, match="is not a folder"):
        check_output(regular / "out.tum", force=False)
    with pytest.raises(ConfigError, match="does not exist"):
        check_output(tmp_path / "missing" / "out.tum", force=False)
    with pytest.raises(ConfigError, match="is a directory"):
        check_output(tmp_path, force=True)


def test_a_run_of_several_outputs_appears_together_or_not_at_all(tmp_path: Path) -> None:
    old = tmp_path / "a.tum"
    old.write_text("keep me")
    new = tmp_path / "sub" / "deeper" / "b.csv"
    paths = [old, new]

    def write(path: Path) -> None:
        path.write_text("new")

    def fail(path: Path) -> None:
        path.write_text("half")
        raise OSError(28, "No space left on device")

    with pytest.raises(OutputError, match=r"b\.csv: cannot write: No space left"):
        write_outputs({old: write, new: fail}, force=True, create_parents=True)
    assert old.read_text() == "keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.tum"]  # created folders removed

    with atomic_outputs(paths, force=True, create_parents=True) as temporaries:
        for temporary in temporaries:
            temporary.write_text("new")
    assert old.read_text() == "new" and new.read_text() == "new"
    assert sorted(p.name for p in new.parent.iterdir()) == ["b.csv"]


def test_two_outputs_naming_one_file_are_refused(tmp_path: Path) -> None:
    with pytest.raises(OutputError, match="is also given as the output") as caught:
        check_outputs([tmp_path / "x.tum", tmp_path / "." / "x.tum"], force=False)
    assert caught.value.path == tmp_path / "." / "x.tum"


def test_cli_errors_name_the_option(tmp_path: Path) -> None:
    existing = tmp_path / "kf.tum"
    existing.write_text("keep me")
    with pytest.raises(click.BadParameter) as caught:
        cli_check_outputs({"--out": tmp_path / "m.map", "--trajectory": existing}, force=False)
    assert caught.value.param_hint == "--trajectory"
    assert "exists; pass --force" in caught.value.format_message()
    with pytest.raises(click.BadParameter) as caught:
        cli_check_outputs({"--out": existing / "m.map", "--trajectory": None}, force=True)
    assert caught.value.param_hint == "--out" and "is not a folder" in str(caught.value)
