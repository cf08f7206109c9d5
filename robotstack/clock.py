"""Injected time: every piece of logic takes a :class:`Clock` and never reads the wall clock.

Stamps are integers of nanoseconds on the stack's monotonic time base.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol, runtime_checkable

NS_PER_S = 1_000_000_000


def seconds_to_ns(seconds: float) -> int:
    """Seconds (float) to integer nanoseconds, rounded to the nearest ns."""
    return round(seconds * NS_PER_S)


def ns_to_seconds(stamp_ns: int) -> float:
    """Integer nanoseconds to seconds (float)."""
    return stamp_ns / NS_PER_S


@runtime_checkable
class Clock(Protocol):
    """A monotonic time source in integer nanoseconds."""

    def now_ns(self) -> int:
        """The current time (ns) on this clock's monotonic base."""
        ...


class MonotonicClock:
    """The real clock: ``time.monotonic_ns``. Only the runtime and drivers' threads hold one."""

    def now_ns(self) -> int:
        return time.monotonic_ns()


class WallClock:
    """The real wall clock: ``time.time_ns`` (ns since the Unix epoch; it may step). Read only
    where a stamp must be dated, injected like any clock: a recording reads it once, at its
    start, to put its monotonic log times on the calendar."""

    def now_ns(self) -> int:
        return time.time_ns()


class ManualClock:
    """A clock that moves only when told to: for tests and offline replay.

    Thread-safe, so a test can step it while a driver thread reads it.
    """

    def __init__(self, start_ns: int = 0) -> None:
        self._now_ns = int(start_ns)
        self._lock = threading.Lock()

    def now_ns(self) -> int:
        with self._lock:
            return self._now_ns

    def advance(self, delta_ns: int) -> int:
        """Move forward by ``delta_ns`` (>= 0) and return the new time."""
        if delta_ns < 0:
            raise ValueError(f"a manual clock cannot move backwards (delta {delta_ns} ns)")
        with self._lock:
            self._now_ns += int(delta_ns)
            return self._now_ns

    def advance_s(self, seconds: float) -> int:
        """Move forward by ``seconds`` and return the new time (ns)."""
        return self.advance(seconds_to_ns(seconds))

    def set(self, stamp_ns: int) -> None:
        """Jump to ``stamp_ns``, which must not lie before the current time."""
        with self._lock:
            if stamp_ns < self._now_ns:
                raise ValueError(
                    f"a manual clock cannot move backwards ({stamp_ns} < {self._now_ns} ns)"
                )
            self._now_ns = int(stamp_ns)


class StampMapper:
    """Maps stamps of a foreign clock domain (e.g. kernel wall-clock CAN stamps, V4L2 monotonic
    buffer stamps) into the stack clock at a driver boundary.

    The offset (stack - foreign) is the minimum observed ``stack_now - foreign``: transport and
    processing delay only ever add, so a sample handled late (a burst after a stall) keeps the
    offset and is mapped to when it really happened. The offset is re-learned on a clock step of
    the foreign domain (an NTP step): a step forward shows as a smaller ``stack_now - foreign``
    and is taken at once; a step back of more than ``jump_threshold_ns`` shows as a foreign stamp
    that runs backwards against the previous sample (samples of one domain are ordered), which a
    late sample never does. A mapped stamp never lies after the stack time it was received at,
    and never runs backwards.
    """

    def __init__(self, *, jump_threshold_ns: int = 500_000_000) -> None:
        self._offset_ns: int | None = None
        self._jump_threshold_ns = jump_threshold_ns
        self._last_foreign_ns: int | None = None
        self._last_mapped_ns: int | None = None
        self.resyncs = 0

    def map(self, foreign_ns: int, received_stack_ns: int) -> int:
        """The stack-clock stamp (ns) of a sample stamped ``foreign_ns`` in its own domain and
        received at ``received_stack_ns`` on the stack clock."""
        candidate = received_stack_ns - foreign_ns
        stepped_back = (
            self._last_foreign_ns is not None
            and foreign_ns < self._last_foreign_ns - self._jump_threshold_ns
        )
        if self._offset_ns is None:
            self._offset_ns = candidate
        elif stepped_back or candidate < self._offset_ns - self._jump_threshold_ns:
            self.resyncs += 1
            self._offset_ns = candidate
        elif candidate < self._offset_ns:
            self._offset_ns = candidate
        self._last_foreign_ns = foreign_ns
        mapped = min(foreign_ns + self._offset_ns, received_stack_ns)
        if self._last_mapped_ns is not None and mapped < self._last_mapped_ns:
            mapped = self._last_mapped_ns
        self._last_mapped_ns = mapped
        return mapped
