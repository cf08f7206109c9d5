"""``robotstack demo`` argument errors are reported before any work starts, naming the option;
``--help`` documents the options of docs/demo.md."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from robotstack.cli.demo import demo
from robotstack.errors import InputError


def test_help_lists_the_documented_options() -> None:
    result = CliRunner().invoke(demo, ["--help"])
    assert result.exit_code == 0, result.output
    for option in ("--quick", "--out", "--record", "--workers", "--cache", "--conditions"):
        assert option in result.output


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["--workers", "0"], "--workers"),
        (["--conditions", "one,two"], "--conditions"),
        (["--conditions", "5"], "drives"),
        (["--realtime-priority", "10"], "--realtime-priority"),
    ],
)
def test_bad_arguments_name_the_option(tmp_path: Path, args: list[str], field: str) -> None:
    result = CliRunner().invoke(
        demo,
        ["--quick", "--out", str(tmp_path / "out"), "--cache", str(tmp_path / "c"), *args],
        standalone_mode=False,
    )
    assert isinstance(result.exception, InputError), result.output
    assert result.exception.field == field
    assert not (tmp_path / "c").exists()  # nothing was built
