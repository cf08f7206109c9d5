from __future__ import annotations

import importlib

import pytest

from robotstack.errors import InputError
from robotstack.sources import SOURCES, SourceTarget, parse_source_spec


def test_parse_spec_with_query() -> None:
    spec = parse_source_spec("zed2:/dev/video0?mode=HD720&fps=30")
    assert (spec.scheme, spec.target) == ("zed2", "/dev/video0")
    assert spec.params == {"mode": "HD720", "fps": "30"}
    spec.check_known({"mode", "fps"})
    with pytest.raises(InputError, match="fps"):
        spec.check_known({"mode"})


def test_unknown_scheme_names_spec() -> None:
    with pytest.raises(InputError, match="unknown source scheme 'webcam'"):
        parse_source_spec("webcam:0")
    with pytest.raises(InputError):
        parse_source_spec("no-colon")


def test_every_scheme_has_an_opener_that_imports() -> None:
    for scheme, kind in SOURCES.items():
        module_name, _, attr = kind.opener.partition(":")
        assert callable(getattr(importlib.import_module(module_name), attr)), scheme


def test_registry_facts() -> None:
    assert {s for s, k in SOURCES.items() if k.replay} == {"video", "kitti", "dataset"}
    assert SOURCES["zed2"].target is SourceTarget.DEVICE
    assert parse_source_spec("kitti:DIR").kind.target is SourceTarget.PATH


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("x", "not a number: 'x'"),
        ("inf", "must be finite"),
        ("nan", "must be finite"),
        ("0", r"must be within \(0, 60\], got 0\.0"),
        ("-1", r"must be within \(0, 60\]"),
        ("100", r"must be within \(0, 60\], got 100\.0"),
    ],
)
def test_float_getter_rejects_with_spec_and_key(text: str, match: str) -> None:
    spec = parse_source_spec(f"zed2:/dev/video0?fps={text}")
    with pytest.raises(InputError, match=match) as info:
        spec.get_float("fps", 30.0, positive=True, max=60)
    assert "zed2:/dev/video0" in str(info.value) and "fps" in str(info.value)


def test_getters_parse_and_default() -> None:
    spec = parse_source_spec("sim:office?fps=2.5&seed=7&color=1&route=")
    assert spec.get_float("fps", 15.0, positive=True) == 2.5
    assert spec.get_float("speed", 0.5) == 0.5
    assert spec.get_int("seed", 0, min=0) == 7
    assert spec.get_flag("color") is True
    assert spec.get_flag("snap") is False
    assert spec.get_str("route", "loop") == "loop"
    for bad in ("1.5", "1_000", "x", ""):
        with pytest.raises(InputError, match="not an integer"):
            parse_source_spec(f"sim:office?seed={bad}").get_int("seed", 0)
    with pytest.raises(InputError, match="must be >= 0"):
        parse_source_spec("sim:office?seed=-1").get_int("seed", 0, min=0)
    with pytest.raises(InputError, match="expected 0/1"):
        parse_source_spec("sim:office?color=maybe").get_flag("color")
