from pathlib import Path

import pytest

from robotstack.errors import InputError
from robotstack.textfile import read_text


def test_reads_utf8_text(tmp_path: Path) -> None:
    path = tmp_path / "a.txt"
    path.write_text("x ü\n", encoding="utf-8")
    assert read_text(path) == "x ü\n"


def test_errors_name_the_file_and_the_kind(tmp_path: Path) -> None:
    missing = tmp_path / "missing.tum"
    with pytest.raises(InputError, match="cannot read trajectory: No such file") as info:
        read_text(missing, "trajectory")
    assert str(missing) in str(info.value)
    binary = tmp_path / "b.txt"
    binary.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(InputError, match="not UTF-8 text") as info:
        read_text(binary)
    assert str(binary) in str(info.value)
    with pytest.raises(InputError, match="route is not UTF-8 text"):
        read_text(binary, "route")
