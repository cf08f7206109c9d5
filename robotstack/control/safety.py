"""The safety supervisor: decides, every control cycle, what the drive may be asked to do.

- A fresh setpoint passes through (the smoother then shapes it).
- No fresh setpoint within the command timeout → ramp to zero with the normal profile; a new
  setpoint resumes motion (the source of commands paused, nothing is broken).
- No drive feedback within the watchdog, a fault or e-stop reported by the unit, a CAN error, a
  failed send, bus-off, a dead receive thread (anything reported through :meth:`trip`) → stop with
  the hard profile and latch, keeping the reason. Only :meth:`reset` clears a latch, and only
  while feedback is fresh; the old setpoint is dropped, so motion needs a new one.
- Shutdown (SIGINT/SIGTERM) → stop with the hard profile; the driver then sends the disable frame.

It knows nothing of CAN: drivers report events with stack-clock stamps (ns).
"""

from __future__ import annotations

import enum
import threading
from dataclasses import dataclass

from robotstack.clock import NS_PER_S


class SafetyState(enum.Enum):
    """What the supervisor currently allows."""

    ACTIVE = "active"
    TIMED_OUT = "timed_out"
    LATCHED = "latched"
    SHUTDOWN = "shutdown"


@dataclass(frozen=True, slots=True)
class SafetyDecision:
    """The target for this cycle: velocities (m/s, rad/s), whether to use the hard stop profile,
    the state, and why motion is limited (None when it is not)."""

    target_v_m_s: float
    target_omega_rad_s: float
    hard: bool
    state: SafetyState
    reason: str | None = None


@dataclass(frozen=True, slots=True)
class Trip:
    """One latched fault: when (ns, stack clock) and why."""

    stamp_ns: int
    reason: str


class SafetySupervisor:
    """See the module docstring. ``start_ns`` arms the feedback watchdog (stack clock)."""

    def __init__(
        self,
        *,
        command_timeout_s: float = 0.5,
        feedback_watchdog_s: float = 0.2,
        start_ns: int,
    ) -> None:
        self._timeout_ns = round(command_timeout_s * NS_PER_S)
        self._watchdog_ns = round(feedback_watchdog_s * NS_PER_S)
        self._lock = threading.Lock()
        self._setpoint: tuple[float, float] | None = None
        self._setpoint_ns = start_ns
        self._feedback_ns = start_ns
        self._latched: Trip | None = None
        self._shutdown_reason: str | None = None
        self.trips: list[Trip] = []

    @property
    def latched(self) -> Trip | None:
        """The fault that holds the drive stopped, if any."""
        return self._latched

    @property
    def latched_reason(self) -> str | None:
        """Why the drive is held stopped, None when no fault is latched."""
        return None if self._latched is None else self._latched.reason

    @property
    def shutting_down(self) -> bool:
        """True once :meth:`shutdown` was called."""
        return self._shutdown_reason is not None

    def setpoint(self, v_m_s: float, omega_rad_s: float, stamp_ns: int) -> None:
        """A fresh command from the follower or an operator, at ``stamp_ns``."""
        with self._lock:
            if self._latched is None and self._shutdown_reason is None:
                self._setpoint = (v_m_s, omega_rad_s)
                self._setpoint_ns = stamp_ns

    def feedback(self, stamp_ns: int) -> None:
        """Valid feedback from the drive arrived at ``stamp_ns``."""
        with self._lock:
            self._feedback_ns = max(self._feedback_ns, stamp_ns)

    def trip(self, reason: str, stamp_ns: int) -> None:
        """Stop and latch because of ``reason``; the first reason is kept until reset."""
        with self._lock:
            self._trip(reason, stamp_ns)

    def _trip(self, reason: str, stamp_ns: int) -> None:
        trip = Trip(stamp_ns, reason)
        self.trips.append(trip)
        if self._latched is None:
            self._latched = trip
        self._setpoint = None

    def shutdown(self, reason: str) -> None:
        """Stop for good (hard profile); nothing resumes motion afterwards."""
        with self._lock:
            self._shutdown_reason = reason
            self._setpoint = None

    def reset(self, now_ns: int) -> str | None:
        """Clear a latched fault. Refused while feedback is stale or during shutdown; returns
        None on success or the reason for refusing. Motion needs a new setpoint afterwards."""
        with self._lock:
            if self._shutdown_reason is not None:
                return f"shutting down: {self._shutdown_reason}"
            age_ns = now_ns - self._feedback_ns
            if age_ns > self._watchdog_ns:
                return f"no feedback from the drive for {age_ns / NS_PER_S:.3f} s"
            self._latched = None
            self._setpoint = None
            self._setpoint_ns = now_ns
            return None

    def evaluate(self, now_ns: int) -> SafetyDecision:
        """The decision for the control cycle at ``now_ns``."""
        with self._lock:
            if self._shutdown_reason is not None:
                return SafetyDecision(0.0, 0.0, True, SafetyState.SHUTDOWN, self._shutdown_reason)
            age_ns = now_ns - self._feedback_ns
            if age_ns > self._watchdog_ns and self._latched is None:
                self._trip(
                    f"no feedback from the drive for {age_ns / NS_PER_S:.3f} s "
                    f"(watchdog {self._watchdog_ns / NS_PER_S:.3f} s)",
                    now_ns,
                )
            if self._latched is not None:
                return SafetyDecision(0.0, 0.0, True, SafetyState.LATCHED, self._latched.reason)
            setpoint_age_ns = now_ns - self._setpoint_ns
            if self._setpoint is None or setpoint_age_ns > self._timeout_ns:
                why = (
                    "no setpoint yet"
                    if self._setpoint is None
                    else f"no fresh setpoint for {setpoint_age_ns / NS_PER_S:.3f} s"
                )
                return SafetyDecision(0.0, 0.0, False, SafetyState.TIMED_OUT, why)
            v, omega = self._setpoint
            return SafetyDecision(v, omega, False, SafetyState.ACTIVE)
