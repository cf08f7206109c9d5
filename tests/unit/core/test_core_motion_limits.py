"""MotionLimits: the one type of a drive's limits (CAN profile and smoother)."""

from __future__ import annotations

import dataclasses
import math

import pytest

from robotstack.config import ConfigView
from robotstack.control.smoother import VelocitySmoother
from robotstack.drivers.joyunit.profile import load_profile
from robotstack.errors import ConfigError
from robotstack.motion_limits import FIELDS, STOP_PAIRS, MotionLimits

LIMITS = load_profile("joyunit-x").limits


def test_the_profile_and_the_smoother_share_one_type() -> None:
    assert type(LIMITS) is MotionLimits
    smoother = VelocitySmoother(LIMITS, track_m=0.56)
    assert smoother.limits is LIMITS


@pytest.mark.parametrize("field", FIELDS)
@pytest.mark.parametrize("value", [0.0, -1.0, math.inf, math.nan])
def test_every_field_must_be_positive_and_finite(field: str, value: float) -> None:
    with pytest.raises(ConfigError, match=rf"^{field}: must be") as info:
        dataclasses.replace(LIMITS, **{field: value})
    assert info.value.field == field


@pytest.mark.parametrize("field", ["max_forward_m_s", "max_reverse_m_s"])
def test_speeds_within_the_wheel_speed(field: str) -> None:
    with pytest.raises(ConfigError, match=rf"^{field}: must not exceed max_wheel_speed_m_s"):
        dataclasses.replace(LIMITS, **{field: LIMITS.max_wheel_speed_m_s + 0.01})
    assert getattr(dataclasses.replace(LIMITS, **{field: LIMITS.max_wheel_speed_m_s}), field)


@pytest.mark.parametrize(("normal", "hard"), STOP_PAIRS)
def test_stop_profile_never_softer(normal: str, hard: str) -> None:
    softer = getattr(LIMITS, normal) * 0.5
    with pytest.raises(ConfigError, match=rf"^{hard}: the stop profile must not be softer"):
        dataclasses.replace(LIMITS, **{hard: softer, normal: getattr(LIMITS, normal)})


def test_config_view_build_rehomes_onto_file_and_key() -> None:
    values = dataclasses.asdict(LIMITS) | {"max_reverse_m_s": 5.0}
    view = ConfigView({}, source="p.toml", prefix="limits", origins={"limits.x": "VAR"})
    with pytest.raises(ConfigError) as info:
        view.build(MotionLimits, **values)
    assert str(info.value).startswith("p.toml: limits.max_reverse_m_s: must not exceed")
