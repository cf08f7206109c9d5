"""SelectorParams: defaults, validation at construction and at load from configuration."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from robotstack.config import ConfigView, load_layered
from robotstack.errors import ConfigError
from robotstack.selection import SelectorParams


def test_defaults_are_the_papers() -> None:
    params = SelectorParams()
    assert (params.window, params.alpha, params.e_th_m) == (100, 0.2, 0.2)
    assert params.max_age_ns == 200_000_000
    assert params.max_gap_s is None and params.max_gap_ns == 300_000_000  # 1.5 x max_age_s
    assert SelectorParams(max_age_s=0.5).gap_s == 0.75
    assert SelectorParams(max_age_s=0.5, max_gap_s=0.1).gap_s == 0.1


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"window": 0}, "window"),
        ({"window": -3}, "window"),
        ({"window": True}, "window"),
        ({"alpha": -0.01}, "alpha"),
        ({"alpha": 1.01}, "alpha"),
        ({"alpha": math.nan}, "alpha"),
        ({"e_th_m": 0.0}, "e_th_m"),
        ({"e_th_m": -0.2}, "e_th_m"),
        ({"e_th_m": math.inf}, "e_th_m"),
        ({"e_th_m": math.nan}, "e_th_m"),
        ({"max_age_s": 0.0}, "max_age_s"),
        ({"max_gap_s": -0.1}, "max_gap_s"),
        ({"max_gap_s": math.inf}, "max_gap_s"),
        ({"start_quorum": 0}, "start_quorum"),
        ({"bridge_gaps": 1}, "bridge_gaps"),
    ],
)
def test_out_of_range_values_are_rejected(kwargs: dict[str, float], field: str) -> None:
    with pytest.raises(ConfigError) as info:
        SelectorParams(**kwargs)  # type: ignore[arg-type]
    assert info.value.field == field


@pytest.mark.parametrize("alpha", [0.0, 1.0])
def test_alpha_bounds_are_inclusive(alpha: float) -> None:
    assert SelectorParams(alpha=alpha).alpha == alpha


def test_from_config_reads_the_table_and_names_file_and_key(tmp_path: Path) -> None:
    path = tmp_path / "robot.toml"
    path.write_text(
        "[selector]\nwindow = 50\nalpha = 0.5\ne_th_m = 0.3\nmax_gap_s = 0.4\n", encoding="utf-8"
    )
    view = load_layered(defaults={}, path=path, environ={})
    params = SelectorParams.from_config(view.table("selector"))
    assert params == SelectorParams(window=50, alpha=0.5, e_th_m=0.3, max_gap_s=0.4)
    path.write_text("[selector]\nwindow = 0\n", encoding="utf-8")
    bad = load_layered(defaults={}, path=path, environ={}).table("selector")
    with pytest.raises(ConfigError, match=r"robot\.toml: selector\.window: must be >= 1"):
        SelectorParams.from_config(bad)


def test_environment_overrides_the_file(tmp_path: Path) -> None:
    path = tmp_path / "robot.toml"
    path.write_text("[selector]\nwindow = 50\n", encoding="utf-8")
    view = load_layered(defaults={}, path=path, environ={"ROBOTSTACK_SELECTOR__WINDOW": "7"})
    assert SelectorParams.from_config(view.table("selector")).window == 7


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"windw": 10}, "unknown key"),
        ({"window": 2.5}, "must be an integer"),
        ({"alpha": "high"}, "must be a number"),
        ({"e_th_m": -1.0}, "e_th_m: must be > 0"),
        ({"max_gap_s": -1.0}, "max_gap_s: must be >= 0"),
        ({"max_gap_s": "long"}, "must be a number"),
        ({"bridge_gaps": 1}, "bridge_gaps: must be true or false"),
        ({"start_quorum": 0}, "start_quorum: must be >= 1"),
    ],
)
def test_bad_tables_are_rejected(data: dict[str, object], message: str) -> None:
    view = ConfigView(data, source="robot.toml", prefix="selector")
    with pytest.raises(ConfigError, match=message):
        SelectorParams.from_config(view)
