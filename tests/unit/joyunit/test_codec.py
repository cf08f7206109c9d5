"""Encode/decode round trips for both profiles, and malformed frames."""

from __future__ import annotations

import math

import can
import pytest

from robotstack.drivers.joyunit import (
    BatteryReading,
    DriveStatus,
    MalformedFrameError,
    ProfileCodec,
    WheelFeedback,
)
from robotstack.drivers.joyunit.codec import twist_from_wheels, wheels_from_twist
from robotstack.drivers.joyunit.profile import CommandMode, Profile


@pytest.mark.parametrize(("v", "omega"), [(0.0, 0.0), (0.8, 0.0), (-0.5, 0.4), (0.3, -1.0)])
def test_command_round_trip(profile: Profile, v: float, omega: float) -> None:
    codec = ProfileCodec(profile)
    msg = codec.encode_command(v, omega, enable=True, counter=21)
    assert msg.arbitration_id == profile.command.message.frame_id
    assert msg.is_extended_id == profile.is_extended(msg.arbitration_id)
    command = codec.decode_command(msg)
    back_v, back_omega = twist_from_wheels(
        command.left_m_s, command.right_m_s, profile.geometry.track_width_m
    )
    assert back_v == pytest.approx(v, abs=2e-3)
    assert back_omega == pytest.approx(omega, abs=1e-2)
    assert command.enable
    assert command.counter == 21 % profile.command.counter_modulus


def test_disable_flag_and_counter_wrap(profile: Profile) -> None:
    codec = ProfileCodec(profile)
    modulus = profile.command.counter_modulus
    command = codec.decode_command(codec.encode_command(0, 0, enable=False, counter=modulus + 3))
    assert not command.enable and command.counter == 3


def test_command_is_clamped_to_signal_range(profile: Profile) -> None:
    codec = ProfileCodec(profile)
    command = codec.decode_command(codec.encode_command(50.0, 0.0, enable=True, counter=0))
    assert 1.0 < command.left_m_s <= 2.1


def test_checksum_mismatch_is_malformed(profile: Profile) -> None:
    codec = ProfileCodec(profile)
    msg = codec.encode_command(0.4, 0.1, enable=True, counter=1)
    data = bytearray(msg.data)
    data[0] ^= 0x01
    msg.data = data
    with pytest.raises(MalformedFrameError, match="checksum"):
        codec.decode_command(msg)


def test_feedback_round_trip(profile: Profile) -> None:
    codec = ProfileCodec(profile)
    if profile.feedback.count_modulus is not None:
        modulus = profile.feedback.count_modulus
        msg = codec.encode_feedback_counts(modulus + 5, -7)
        decoded = codec.decode(msg, 10, 20)
        assert isinstance(decoded, WheelFeedback)
        assert decoded.counts == (5, modulus - 7)
        assert decoded.count_modulus == modulus
    else:
        msg = codec.encode_feedback_speeds(3.0, -2.5)
        decoded = codec.decode(msg, 10, 20)
        assert isinstance(decoded, WheelFeedback)
        assert decoded.speeds_rad_s is not None
        assert decoded.speeds_rad_s[0] == pytest.approx(3.0, abs=2e-3)
        assert decoded.speeds_rad_s[1] == pytest.approx(-2.5, abs=2e-3)
    assert (decoded.stamp_ns, decoded.original_stamp_ns) == (10, 20)


def test_wheelspeed_profile_mirrors_the_right_motor() -> None:
    from robotstack.drivers.joyunit import load_profile

    profile = load_profile("joyunit-x-wheelspeed")
    codec = ProfileCodec(profile)
    msg = codec.encode_feedback_speeds(2.0, 2.0)
    raw = profile.feedback.message.decode(msg.data)
    rpm = 2.0 * 60 / math.tau
    assert raw["RearLeftRpm"] == pytest.approx(rpm, abs=0.01)
    assert raw["RearRightRpm"] == pytest.approx(-rpm, abs=0.01)
    assert raw["FrontLeftRpm"] == 0


def test_status_and_battery_round_trip(profile: Profile) -> None:
    codec = ProfileCodec(profile)
    states = profile.status
    msg = codec.encode_status(
        state=states.fault_state, fault_code=0x21, estop=True, battery_voltage_v=24.6
    )
    status = codec.decode(msg, 5, None)
    assert isinstance(status, DriveStatus)
    assert status.faulted and status.estop and status.fault_code == 0x21
    assert status.fault_reason is not None and "emergency stop" in status.fault_reason
    ok = codec.decode(codec.encode_status(state=states.host_control_state), 6, None)
    assert isinstance(ok, DriveStatus) and ok.host_control and ok.fault_reason is None
    battery = profile.battery
    assert battery is not None
    if battery.cycle_time_s is None:
        assert status.battery_voltage_v == pytest.approx(24.6)
    else:
        reading = codec.decode(codec.encode_battery(24.6), 7, None)
        assert isinstance(reading, BatteryReading)
        assert reading.voltage_v == pytest.approx(24.6)


def test_malformed_frames(profile: Profile) -> None:
    codec = ProfileCodec(profile)
    good = codec.encode_status(state=profile.status.ready_state)
    short = can.Message(
        arbitration_id=good.arbitration_id, is_extended_id=good.is_extended_id, data=b"\x01"
    )
    with pytest.raises(MalformedFrameError, match="wrong length"):
        codec.decode(short, 0, None)
    with pytest.raises(MalformedFrameError, match="unknown frame ID"):
        codec.decode(
            can.Message(arbitration_id=0x7FE, is_extended_id=False, data=b"\0" * 8), 0, None
        )
    # Same number, other ID width: not the profile's frame.
    flipped = can.Message(
        arbitration_id=good.arbitration_id & 0x7FF,
        is_extended_id=not good.is_extended_id,
        data=good.data,
    )
    with pytest.raises(MalformedFrameError):
        codec.decode(flipped, 0, None)


def test_out_of_range_value_names_the_signal() -> None:
    from robotstack.drivers.joyunit import load_profile

    profile = load_profile("joyunit-x")
    codec = ProfileCodec(profile)
    msg = can.Message(arbitration_id=0x110, is_extended_id=False, data=b"\x7f" * 8)
    with pytest.raises(MalformedFrameError, match="UnitStatus: BatteryVoltage"):
        codec.decode(msg, 0, None)


def test_twist_wheel_kinematics_are_inverse() -> None:
    left, right = wheels_from_twist(0.7, -0.9, 0.56)
    assert twist_from_wheels(left, right, 0.56) == pytest.approx((0.7, -0.9))


def test_twist_command_uses_body_signals() -> None:
    from robotstack.drivers.joyunit import load_profile

    profile = load_profile("joyunit-x-wheelspeed")
    assert profile.command.mode is CommandMode.TWIST
    msg = ProfileCodec(profile).encode_command(0.5, 0.25, enable=True, counter=0)
    raw = profile.command.message.decode(msg.data)
    assert raw["LinearVelocity"] == pytest.approx(0.5)
    assert raw["AngularVelocity"] == pytest.approx(0.25)
