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

    The offset (stack - foreign) is learned from the first sample as the minimum observed
    ``stack_now - foreign`` (transport delay only ever adds), and re-learned when the foreign clock
    jumps (an NTP step) by more than ``jump_threshold_ns`` against the stack clock. A mapped stamp
    never lies after the stack time it was received at, and never runs backwards.
    """

    def __init__(self, *, jump_threshold_ns: int = 500_000_000) -> None:
        self._offset_ns: int | None = None
        self._jump_threshold_ns = jump_threshold_ns
        self._last_mapped_ns: int | None = None
        self.resyncs = 0

    def map(self, foreign_ns: int, received_stack_ns: int) -> int:
        """The stack-clock stamp (ns) of a sample stamped ``foreign_ns`` in its own domain and
        received at ``received_stack_ns`` on the stack clock."""
        candidate = received_stack_ns - foreign_ns
        if self._offset_ns is None or abs(candidate - self._offset_ns) > self._jump_threshold_ns:
            if self._offset_ns is not None:
                self.resyncs += 1
            self._offset_ns = candidate
        elif candidate < self._offset_ns:
            self._offset_ns = candidate
        mapped = min(foreign_ns + self._offset_ns, received_stack_ns)
        if self._last_mapped_ns is not None and mapped < self._last_mapped_ns:
            mapped = self._last_mapped_ns
        self._last_mapped_ns = mapped
        return mapped
