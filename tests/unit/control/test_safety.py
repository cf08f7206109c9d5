"""The safety supervisor: command timeout, watchdog, latching, reset, shutdown."""

from __future__ import annotations

from robotstack.control.safety import SafetyState, SafetySupervisor

MS = 1_000_000


def make() -> SafetySupervisor:
    return SafetySupervisor(command_timeout_s=0.5, feedback_watchdog_s=0.2, start_ns=0)


def test_no_setpoint_means_zero() -> None:
    decision = make().evaluate(10 * MS)
    assert (decision.target_v_m_s, decision.target_omega_rad_s) == (0.0, 0.0)
    assert decision.state is SafetyState.TIMED_OUT and not decision.hard


def test_fresh_setpoint_passes_and_times_out() -> None:
    s = make()
    s.setpoint(0.5, 0.1, 0)
    s.feedback(400 * MS)
    assert s.evaluate(400 * MS).target_v_m_s == 0.5
    assert s.evaluate(500 * MS).state is SafetyState.ACTIVE
    s.feedback(501 * MS)
    late = s.evaluate(501 * MS)
    assert late.state is SafetyState.TIMED_OUT and late.target_v_m_s == 0.0 and not late.hard
    assert late.reason is not None and "no fresh setpoint" in late.reason
    s.setpoint(0.3, 0.0, 510 * MS)
    assert s.evaluate(510 * MS).target_v_m_s == 0.3
    assert s.latched is None


def test_watchdog_latches_and_reset_needs_fresh_feedback() -> None:
    s = make()
    s.setpoint(0.5, 0.0, 0)
    assert s.evaluate(200 * MS).state is SafetyState.ACTIVE
    decision = s.evaluate(201 * MS)
    assert decision.state is SafetyState.LATCHED and decision.hard
    assert decision.reason is not None and "no feedback" in decision.reason
    s.setpoint(0.5, 0.0, 210 * MS)  # ignored while latched
    assert s.evaluate(210 * MS).target_v_m_s == 0.0
    refusal = s.reset(300 * MS)
    assert refusal is not None and "no feedback" in refusal
    s.feedback(300 * MS)
    assert s.reset(300 * MS) is None
    assert s.latched_reason is None
    decision = s.evaluate(310 * MS)
    assert decision.state is SafetyState.TIMED_OUT  # the old setpoint is gone


def test_first_trip_reason_is_kept() -> None:
    s = make()
    s.trip("drive reports emergency stop", 5)
    s.trip("CAN send failed", 6)
    assert s.latched_reason == "drive reports emergency stop"
    assert [t.reason for t in s.trips] == ["drive reports emergency stop", "CAN send failed"]


def test_shutdown_is_final() -> None:
    s = make()
    s.setpoint(0.5, 0.0, 0)
    s.shutdown("SIGTERM")
    decision = s.evaluate(1 * MS)
    assert decision.state is SafetyState.SHUTDOWN and decision.hard
    assert decision.target_v_m_s == 0.0 and decision.reason == "SIGTERM"
    s.setpoint(0.5, 0.0, 2 * MS)
    s.feedback(2 * MS)
    assert s.reset(2 * MS) is not None
    assert s.evaluate(3 * MS).state is SafetyState.SHUTDOWN
