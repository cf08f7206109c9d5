"""The one range check (robotstack.ranges): types, finiteness, bounds, field names."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest

from robotstack.errors import ConfigError, InputError
from robotstack.ranges import (
    COUNT,
    FINITE,
    NON_NEGATIVE,
    POSITIVE,
    Range,
    check_fields,
    check_value,
)


@pytest.mark.parametrize(
    ("allowed", "value", "problem"),
    [
        (POSITIVE, 0.0, "must be > 0, got 0.0"),
        (POSITIVE, -1, "must be > 0, got -1"),
        (POSITIVE, math.inf, "must be finite, got inf"),
        (POSITIVE, math.nan, "must be finite, got nan"),
        (POSITIVE, 10**400, "must be finite"),
        (POSITIVE, True, "must be a number, got True"),
        (POSITIVE, "1", "must be a number, got '1'"),
        (NON_NEGATIVE, -0.5, "must be >= 0, got -0.5"),
        (COUNT, 0, "must be >= 1, got 0"),
        (COUNT, 2.0, "must be an integer, got 2.0"),
        (COUNT, False, "must be an integer, got False"),
        (FINITE, -math.inf, "must be finite, got -inf"),
        (Range(0.0, 1.0), 1.5, "must be within [0, 1], got 1.5"),
        (Range(0.0, 1.0, low_open=True), 0.0, "must be within (0, 1], got 0.0"),
        (Range(1.0, 2.0, high_open=True), 2.0, "must be within [1, 2), got 2.0"),
        (Range(high=0.25), 0.5, "must be <= 0.25, got 0.5"),
        (Range(high=5, high_open=True), 5, "must be < 5, got 5"),
        (Range(1, 8_000_000, integer=True), 9_000_000, "must be within [1, 8000000]"),
    ],
)
def test_problem_names_what_is_wrong(allowed: Range, value: object, problem: str) -> None:
    found = allowed.problem(value)
    assert found is not None and found.startswith(problem)


@pytest.mark.parametrize(
    ("allowed", "value"),
    [
        (POSITIVE, 1e-300),
        (NON_NEGATIVE, 0),
        (COUNT, 10**400),
        (FINITE, -1e308),
        (Range(0.0, 1.0), 1.0),
        (Range(0.0, 1.0), 0),
    ],
)
def test_values_within_pass(allowed: Range, value: object) -> None:
    assert allowed.problem(value) is None


def test_bounds_of_the_getters() -> None:
    assert Range.bounds(positive=True, max=5.0) == Range(0.0, 5.0, low_open=True)
    assert Range.bounds(min=1.0) == Range(1.0)


@dataclass
class _Params:
    rate_hz: float
    ratios: tuple[float, ...]


def test_check_fields_raises_the_first_problem_naming_the_field() -> None:
    ranges = {"rate_hz": POSITIVE, "ratios": Range(0.0, 1.0, low_open=True)}
    check_fields(_Params(1.0, (0.5, 1.0)), ranges)
    with pytest.raises(ConfigError, match=r"^rate_hz: must be > 0") as info:
        check_fields(_Params(0.0, (0.0,)), ranges)
    assert info.value.field == "rate_hz" and info.value.source is None
    with pytest.raises(ConfigError, match=r"^ratios\[1\]: must be within \(0, 1\]"):
        check_fields(_Params(1.0, (0.5, 1.5)), ranges)


def test_check_fields_takes_the_error_class_and_source() -> None:
    with pytest.raises(InputError) as info:
        check_fields(_Params(math.nan, ()), {"rate_hz": POSITIVE}, source="x.c", error=InputError)
    assert type(info.value) is InputError
    assert str(info.value) == "x.c: rate_hz: must be finite, got nan"


def test_check_value_names_source_and_field() -> None:
    check_value(0.5, POSITIVE, "Baseline")
    with pytest.raises(InputError, match=r"^x\.conf \[STEREO\]: Baseline: must be > 0, got 0"):
        check_value(0, POSITIVE, "Baseline", source="x.conf [STEREO]", error=InputError)


def test_numpy_scalars_are_numbers_quoted_as_printed() -> None:
    import numpy as np

    assert COUNT.problem(np.int64(3)) is None and POSITIVE.problem(np.float32(0.5)) is None
    assert POSITIVE.problem(np.float64(-1.5)) == "must be > 0, got -1.5"
    assert COUNT.problem(np.float64(2.0)) == "must be an integer, got 2.0"
