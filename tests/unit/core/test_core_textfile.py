from pathlib import Path

import pytest

from robotstack.config import load_toml
from robotstack.errors import ConfigError, InputError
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


def test_one_decoding_rule_for_text_and_toml(tmp_path: Path) -> None:
    """read_text is the decoding of every text loader, load_toml's too: a byte-order mark is
    dropped, the first byte that is not UTF-8 is named with its offset, and the error class is
    the caller's (ConfigError for TOML)."""
    path = tmp_path / "bom.tum"
    path.write_bytes(b"\xef\xbb\xbf# stamp\n")
    assert read_text(path) == "# stamp\n"
    latin = tmp_path / "latin1.toml"
    latin.write_bytes(b'name = "Gr\xfcn"\n')
    with pytest.raises(InputError, match=r"not UTF-8 text \(byte 0xfc at offset 10\)"):
        read_text(latin)
    with pytest.raises(ConfigError, match=r"latin1\.toml: not UTF-8 text \(byte 0xfc"):
        load_toml(latin)
    with pytest.raises(ConfigError, match="cannot read: No such file"):
        load_toml(tmp_path / "missing.toml")
