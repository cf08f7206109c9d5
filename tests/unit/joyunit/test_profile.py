"""Profile loading: both shipped profiles, and errors that name file, message and signal."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from robotstack.drivers.joyunit.profile import (
    PROFILES_DIR,
    CommandMode,
    FeedbackKind,
    builtin_profiles,
    load_profile,
)
from robotstack.errors import ConfigError


def test_builtin_profiles_are_listed_and_load() -> None:
    names = builtin_profiles()
    assert {"joyunit-x", "joyunit-x-wheelspeed"} <= set(names)
    for name in names:
        profile = load_profile(name)
        assert profile.name == name
        assert not profile.verified


def test_profiles_are_differently_shaped() -> None:
    x = load_profile("joyunit-x")
    w = load_profile("joyunit-x-wheelspeed")
    assert x.command.mode is CommandMode.WHEEL_SPEED and w.command.mode is CommandMode.TWIST
    assert x.feedback.kind is FeedbackKind.ENCODER_COUNTS
    assert w.feedback.kind is FeedbackKind.WHEEL_SPEED
    assert x.feedback.counter_bits == 16 and x.feedback.count_modulus == 65536
    assert len(w.feedback.message.signals) == 4
    assert not set(x.all_ids) & set(w.all_ids)
    assert all(w.is_extended(i) for i in w.all_ids)
    assert w.feedback.message.signals[0].byte_order == "big_endian"
    assert x.geometry.counts_per_wheel_rev == 1024 * 32


def test_filters_cover_only_received_ids() -> None:
    profile = load_profile("joyunit-x")
    filters = profile.can_filters(profile.host_rx_ids)
    assert {f["can_id"] for f in filters} == {0x190, 0x110}
    assert all(f["can_mask"] == 0x7FF and not f["extended"] for f in filters)


def _copy(tmp_path: Path, name: str = "joyunit-x") -> tuple[Path, Path]:
    toml = tmp_path / f"{name}.toml"
    dbc = tmp_path / f"{name}.dbc"
    shutil.copy(PROFILES_DIR / f"{name}.toml", toml)
    shutil.copy(PROFILES_DIR / f"{name}.dbc", dbc)
    return toml, dbc


def test_profile_by_path(tmp_path: Path) -> None:
    toml, _ = _copy(tmp_path)
    assert load_profile(toml).source == toml
    assert load_profile(str(toml)).name == "joyunit-x"


def test_unknown_profile_names_builtins() -> None:
    with pytest.raises(ConfigError, match="joyunit-x"):
        load_profile("no-such-profile")


def test_missing_message_names_file_key_and_message(tmp_path: Path) -> None:
    toml, _ = _copy(tmp_path)
    toml.write_text(toml.read_text().replace('message = "WheelEncoders"', 'message = "Wheels"'))
    with pytest.raises(ConfigError) as info:
        load_profile(toml)
    text = str(info.value)
    assert str(toml) in text and "feedback.message" in text and "'Wheels'" in text


def test_missing_signal_names_message_and_signal(tmp_path: Path) -> None:
    toml, _ = _copy(tmp_path)
    toml.write_text(toml.read_text().replace('left = "LeftCount"', 'left = "LeftTicks"'))
    with pytest.raises(ConfigError) as info:
        load_profile(toml)
    text = str(info.value)
    assert "feedback.left" in text and "'LeftTicks'" in text and "'WheelEncoders'" in text


def test_bad_dbc_names_the_dbc(tmp_path: Path) -> None:
    toml, dbc = _copy(tmp_path)
    dbc.write_text(dbc.read_text().replace("BO_ 400 WheelEncoders: 8", "BO_ 400 WheelEncoders 8"))
    with pytest.raises(ConfigError) as info:
        load_profile(toml)
    assert str(dbc) in str(info.value)


def test_missing_dbc_file(tmp_path: Path) -> None:
    toml, dbc = _copy(tmp_path)
    dbc.unlink()
    with pytest.raises(ConfigError, match=r"profile\.dbc.*not found"):
        load_profile(toml)


def test_unknown_key_is_rejected(tmp_path: Path) -> None:
    toml, _ = _copy(tmp_path)
    toml.write_text(toml.read_text().replace("[limits]\n", "[limits]\nmax_speed = 3.0\n"))
    with pytest.raises(ConfigError, match=r"limits\.max_speed: unknown key"):
        load_profile(toml)


def test_counter_signal_must_be_raw_unsigned(tmp_path: Path) -> None:
    toml, _ = _copy(tmp_path)
    text = toml.read_text().replace('message = "WheelEncoders"', 'message = "UnitStatus"')
    text = text.replace('left = "LeftCount"', 'left = "BatteryVoltage"')
    text = text.replace('right = "RightCount"', 'right = "FaultCode"')
    toml.write_text(text)
    with pytest.raises(ConfigError, match=r"BatteryVoltage.*unsigned raw integer"):
        load_profile(toml)


def test_checksum_must_be_a_whole_byte(tmp_path: Path) -> None:
    toml, _ = _copy(tmp_path)
    toml.write_text(toml.read_text().replace('checksum = "Checksum"', 'checksum = "AliveCounter"'))
    with pytest.raises(ConfigError, match=r"command\.checksum.*AliveCounter"):
        load_profile(toml)


def test_stop_profile_must_be_harder(tmp_path: Path) -> None:
    toml, _ = _copy(tmp_path)
    toml.write_text(
        toml.read_text().replace("stop_linear_accel_m_s2 = 1.5", "stop_linear_accel_m_s2 = 0.1")
    )
    with pytest.raises(
        ConfigError, match=r"limits\.stop_linear_accel_m_s2: the stop profile must not be softer"
    ) as info:
        load_profile(toml)
    assert info.value.source == str(toml)


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("max_forward_m_s = 1.25", "max_forward_m_s = 2.0", "max_forward_m_s: must not exceed"),
        ("max_reverse_m_s = 0.69", "max_reverse_m_s = 0", "max_reverse_m_s: must be > 0"),
        ("command_timeout_s = 0.5", "command_timeout_s = inf", "command_timeout_s: must be fin"),
        ("feedback_watchdog_s = 0.2", 'feedback_watchdog_s = "x"', "feedback_watchdog_s: must be"),
    ],
)
def test_limits_are_checked_naming_file_and_key(
    tmp_path: Path, old: str, new: str, message: str
) -> None:
    toml, _ = _copy(tmp_path)
    assert old in toml.read_text()
    toml.write_text(toml.read_text().replace(old, new))
    with pytest.raises(ConfigError, match=rf"limits\.{message}") as info:
        load_profile(toml)
    assert info.value.source == str(toml)


def test_with_calibration_overrides_only_given_values() -> None:
    profile = load_profile("joyunit-x").with_calibration(left_radius_multiplier=1.01)
    assert profile.geometry.left_radius_m == pytest.approx(0.3048 * 1.01)
    assert profile.geometry.right_radius_multiplier == 1.0


def test_watchdog_must_cover_two_feedback_cycles(tmp_path: Path) -> None:
    toml, _ = _copy(tmp_path)
    toml.write_text(
        toml.read_text().replace("feedback_watchdog_s = 0.2", "feedback_watchdog_s = 0.03")
    )
    with pytest.raises(ConfigError, match=r"limits\.feedback_watchdog_s: must be at least twice"):
        load_profile(toml)


def test_command_must_not_be_a_received_message(tmp_path: Path) -> None:
    toml, _ = _copy(tmp_path)
    text = toml.read_text()
    text = text.replace('[battery]\nmessage = "UnitStatus"', '[battery]\nmessage = "HostCommand"')
    text = text.replace('signal = "BatteryVoltage"', 'signal = "Checksum"')
    toml.write_text(text)
    with pytest.raises(ConfigError, match=r"command\.message: must not be a message the host"):
        load_profile(toml)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        # an offset that puts 0 m/s at raw -130000, beyond 16 bits (was OverflowError at the
        # first command the control loop encoded)
        ("(0.0005,0) [-2|2]", "(0.0005,65) [-2|2]"),
        # a range that leaves out 0 (was an InputError naming the message only)
        ("(0.0005,0) [-2|2]", "(0.0005,0) [7|2]"),
        # a range bound the raw width cannot hold: the codec clamps to it
        ("(0.0005,0) [-2|2]", "(0.0005,0) [-20|20]"),
    ],
)
def test_a_command_signal_that_cannot_encode_a_stop_or_its_range_is_refused(
    tmp_path: Path, edit: str, message: str
) -> None:
    """Found by test_fuzz_loaders: the profile loaded and the first stop command failed."""
    toml, dbc = _copy(tmp_path, "joyunit-x-wheelspeed")
    text = dbc.read_text()
    assert edit in text
    dbc.write_text(text.replace(edit, message, 1))
    with pytest.raises(ConfigError) as info:
        load_profile(toml)
    text = str(info.value)
    assert str(toml) in text and "command.linear" in text and "'LinearVelocity'" in text
    assert dbc.name in text and ("a stop" in text or "range" in text)
