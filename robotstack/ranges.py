"""One range check for every validated number: configuration keys, profile keys, source-spec
parameters, calibrations and the parameter dataclasses.

A :class:`Range` is an interval (each end closed or open, or absent) of finite numbers, or of
integers. :meth:`Range.problem` says what is wrong with a value (``None`` when it fits) in the
words every error uses: ``must be a number``/``must be an integer``, ``must be finite``,
``must be > 0``, ``must be within (0, 1]``, each with ``got <value>``. :func:`check_fields` checks
named fields of an object (:func:`check_value` one value) and raises the first problem as an
error naming the field; the configuration loaders re-home such an error onto their file and key.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass

from robotstack.errors import ConfigError, InputError


@dataclass(frozen=True)
class Range:
    """Finite numbers (integers when ``integer``) from ``low`` to ``high``; an end that is
    ``None`` is unbounded, an open end excludes its bound. NumPy scalars count as numbers and
    integers; booleans never do."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    integer: bool = False

    @staticmethod
    def bounds(
        *, min: float | None = None, max: float | None = None, positive: bool = False
    ) -> Range:
        """The range of the getters' keywords: ``[min, max]``, or ``(0, max]`` when
        ``positive`` (which replaces ``min``)."""
        return Range(0.0 if positive else min, max, low_open=positive)

    def describe(self) -> str:
        """The bounds as an error states them: ``> 0``, ``>= 1``, ``within (0, 1]``."""
        low, high = self.low, self.high
        if low is not None and high is not None:
            left = "(" if self.low_open else "["
            right = ")" if self.high_open else "]"
            return f"within {left}{_show(low)}, {_show(high)}{right}"
        if low is not None:
            return f"{'>' if self.low_open else '>='} {_show(low)}"
        if high is not None:
            return f"{'<' if self.high_open else '<='} {_show(high)}"
        return "finite"

    def contains(self, number: float) -> bool:
        """Whether a finite ``number`` lies within the bounds."""
        low, high = self.low, self.high
        if low is not None and (number <= low if self.low_open else number < low):
            return False
        return not (high is not None and (number >= high if self.high_open else number > high))

    def problem(self, value: object) -> str | None:
        """What is wrong with ``value`` (its type, finiteness, then bounds), or ``None``."""
        number: float
        if self.integer:
            if isinstance(value, bool) or not isinstance(value, numbers.Integral):
                return f"must be an integer, got {_got(value)}"
            number = int(value)
        else:
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                return f"must be a number, got {_got(value)}"
            try:
                number = float(value)
            except OverflowError:  # an integer beyond the float range
                number = math.inf
            if not math.isfinite(number):
                return f"must be finite, got {_got(value)}"
        if not self.contains(number):
            return f"must be {self.describe()}, got {_got(value)}"
        return None


def _got(value: object) -> str:
    """A value as an error quotes it: numbers as printed (NumPy's too), anything else as repr."""
    number = isinstance(value, numbers.Number) and not isinstance(value, bool)
    return str(value) if number else repr(value)


def _show(bound: float) -> str:
    """A bound as written: ``0``, ``1.5``, ``8000000``."""
    integral = float(bound).is_integer() and abs(bound) < 1e15
    return str(int(bound)) if integral else repr(float(bound))


#: Finite numbers > 0 and >= 0, integers >= 1, and any finite number.
POSITIVE = Range(0.0, low_open=True)
NON_NEGATIVE = Range(0.0)
COUNT = Range(1, integer=True)
FINITE = Range()


def check_value(
    value: object,
    allowed: Range,
    field: str,
    *,
    source: str | None = None,
    error: type[InputError] = ConfigError,
) -> None:
    """Raise ``error`` naming ``field`` (and ``source``) when ``value`` is outside ``allowed``."""
    problem = allowed.problem(value)
    if problem is not None:
        raise error(problem, source=source, field=field)


def check_fields(
    obj: object,
    ranges: Mapping[str, Range],
    *,
    source: str | None = None,
    error: type[InputError] = ConfigError,
) -> None:
    """Raise ``error`` naming the first field of ``obj`` (an attribute name in ``ranges``) that
    is outside its range; a tuple or list field is checked item by item (``name[i]``)."""
    for name, allowed in ranges.items():
        value = getattr(obj, name)
        items = (
            [(f"{name}[{i}]", item) for i, item in enumerate(value)]
            if isinstance(value, tuple | list)
            else [(name, value)]
        )
        for key, item in items:
            check_value(item, allowed, key, source=source, error=error)
