from __future__ import annotations

import pytest

from robotstack.errors import InputError
from robotstack.runtime.sources import OPENERS, parse_source_spec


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


def test_every_scheme_has_an_opener_path() -> None:
    for scheme, target in OPENERS.items():
        module, _, attr = target.partition(":")
        assert module.startswith("robotstack.") and attr, scheme
