"""The ruckig velocity smoother: limits (property test), coupled wheel limit, turning radius,
hard stop profile, failure handling."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from ruckig import RuckigError

from robotstack.control.smoother import VelocitySmoother, VelocityState
from robotstack.errors import ConfigError
from robotstack.motion_limits import MotionLimits

LIMITS = MotionLimits(
    max_forward_m_s=1.25,
    max_reverse_m_s=0.69,
    max_yaw_rate_rad_s=1.2,
    max_wheel_speed_m_s=1.4,
    max_linear_accel_m_s2=0.6,
    max_angular_accel_rad_s2=1.5,
    max_linear_jerk_m_s3=1.5,
    max_angular_jerk_rad_s3=4.0,
    stop_linear_accel_m_s2=1.5,
    stop_angular_accel_rad_s2=3.0,
    stop_linear_jerk_m_s3=6.0,
    stop_angular_jerk_rad_s3=12.0,
    command_timeout_s=0.2,
    feedback_watchdog_s=0.1,
)
TRACK_M = 0.56
EPS = 1e-6

targets = st.lists(
    st.tuples(
        st.floats(-3.0, 3.0),
        st.floats(-4.0, 4.0),
        st.integers(1, 60),  # cycles to hold this target
        st.booleans(),  # hard profile
    ),
    min_size=1,
    max_size=8,
)


@settings(max_examples=60, deadline=None)
@given(targets, st.sampled_from([0.01, 0.02, 0.033]))
def test_never_exceeds_velocity_acceleration_jerk_limits(
    plan: list[tuple[float, float, int, bool]], dt: float
) -> None:
    smoother = VelocitySmoother(LIMITS, track_m=TRACK_M)
    previous = smoother.state
    for v, omega, cycles, hard in plan:
        a_max = (
            (LIMITS.stop_linear_accel_m_s2, LIMITS.stop_angular_accel_rad_s2)
            if hard
            else (LIMITS.max_linear_accel_m_s2, LIMITS.max_angular_accel_rad_s2)
        )
        j_max = (LIMITS.stop_linear_jerk_m_s3, LIMITS.stop_angular_jerk_rad_s3)
        for _ in range(cycles):
            state = smoother.step(v, omega, dt, hard=hard)
            assert -LIMITS.max_reverse_m_s - EPS <= state.v_m_s <= LIMITS.max_forward_m_s + EPS
            assert abs(state.omega_rad_s) <= LIMITS.max_yaw_rate_rad_s + EPS
            # Acceleration within the active profile's limit (or decaying from a harder one).
            assert abs(state.accel_m_s2) <= max(a_max[0], abs(previous.accel_m_s2)) + EPS
            assert abs(state.angular_accel_rad_s2) <= (
                max(a_max[1], abs(previous.angular_accel_rad_s2)) + EPS
            )
            # Velocity changes no faster than the acceleration limits allow.
            assert abs(state.v_m_s - previous.v_m_s) <= LIMITS.stop_linear_accel_m_s2 * dt + EPS
            # Jerk, as the change of acceleration per cycle.
            assert abs(state.accel_m_s2 - previous.accel_m_s2) <= j_max[0] * dt + 1e-5
            assert (
                abs(state.angular_accel_rad_s2 - previous.angular_accel_rad_s2)
                <= j_max[1] * dt + 1e-5
            )
            previous = state
    assert smoother.failures == 0


@settings(max_examples=60, deadline=None)
@given(st.floats(-3.0, 3.0), st.floats(-4.0, 4.0))
def test_clamp_obeys_all_limits_and_keeps_the_turning_radius(v: float, omega: float) -> None:
    smoother = VelocitySmoother(LIMITS, track_m=TRACK_M)
    cv, comega = smoother.clamp(v, omega)
    assert -LIMITS.max_reverse_m_s - EPS <= cv <= LIMITS.max_forward_m_s + EPS
    assert abs(comega) <= LIMITS.max_yaw_rate_rad_s + EPS
    assert abs(cv) + abs(comega) * TRACK_M / 2 <= LIMITS.max_wheel_speed_m_s + EPS
    if abs(v) > 1e-3 and abs(omega) > 1e-3:
        assert cv / comega == pytest.approx(v / omega, rel=1e-9)


def test_non_finite_target_clamps_to_zero() -> None:
    assert VelocitySmoother(LIMITS, track_m=TRACK_M).clamp(math.nan, 0.3) == (0.0, 0.0)


def test_reaches_target_and_ramps_proportionally() -> None:
    smoother = VelocitySmoother(LIMITS, track_m=TRACK_M)
    ratios = []
    for _ in range(300):
        state = smoother.step(0.8, 0.4, 0.02)
        if state.v_m_s > 0.05:
            ratios.append(state.omega_rad_s / state.v_m_s)
    assert smoother.state.v_m_s == pytest.approx(0.8)
    assert smoother.state.omega_rad_s == pytest.approx(0.4)
    # Phase synchronization: the turning radius v/omega holds during the ramp.
    assert max(ratios) == pytest.approx(0.5, rel=1e-3)
    assert min(ratios) == pytest.approx(0.5, rel=1e-3)


def _cycles_to_stop(hard: bool) -> int:
    smoother = VelocitySmoother(LIMITS, track_m=TRACK_M)
    smoother.reset(VelocityState(1.0, 0.0, 0.0, 0.0))
    n = 0
    while not smoother.step(0.0, 0.0, 0.02, hard=hard).is_stopped:
        n += 1
        assert n < 1000
    return n


def test_hard_stop_is_faster() -> None:
    assert _cycles_to_stop(True) < _cycles_to_stop(False)


def test_ruckig_error_means_stop_not_crash(monkeypatch: pytest.MonkeyPatch) -> None:
    smoother = VelocitySmoother(LIMITS, track_m=TRACK_M)
    smoother.reset(VelocityState(1.0, 0.5, 0.0, 0.0))

    def fail(*args: object) -> object:
        raise RuckigError("invalid input")

    monkeypatch.setattr(smoother, "_otg", type("Broken", (), {"calculate": staticmethod(fail)})())
    speeds = [smoother.step(1.0, 0.5, 0.02).v_m_s for _ in range(60)]
    assert smoother.failures == 60
    assert smoother.last_error is not None and "invalid input" in smoother.last_error
    assert speeds == sorted(speeds, reverse=True)
    assert speeds[-1] == 0.0


def test_zero_or_bad_dt_keeps_state() -> None:
    smoother = VelocitySmoother(LIMITS, track_m=TRACK_M)
    assert smoother.step(1.0, 0.0, 0.0) == VelocityState()
    assert smoother.step(1.0, 0.0, math.nan) == VelocityState()


@pytest.mark.parametrize("track_m", [0.0, -0.5, math.inf, math.nan])
def test_track_must_be_a_positive_finite_number(track_m: float) -> None:
    with pytest.raises(ConfigError, match="track_m: must be") as info:
        VelocitySmoother(LIMITS, track_m=track_m)
    assert info.value.field == "track_m"
