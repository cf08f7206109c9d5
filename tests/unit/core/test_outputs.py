"""Outputs refuse existing files unless forced and appear only when writing succeeded."""

from __future__ import annotations

from pathlib import Path

import pytest

from robotstack.errors import ConfigError
from robotstack.outputs import atomic_output, check_output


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
