"""Any vehicle's CAN: receive-only profiles, the plausibility key, DBC strictness and units, role ID
collisions, and range checks on the used signals only."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import can
import pytest
from click.testing import CliRunner

from robotstack.cli.joyunit import joyunit
from robotstack.drivers.joyunit import (
    MalformedFrameError,
    ProfileCodec,
    WheelFeedback,
    load_profile,
)
from robotstack.drivers.joyunit.profile import PROFILES_DIR
from robotstack.drivers.joyunit.virtual import unique_channel
from robotstack.errors import ConfigError

CAR_PROFILE = Path(__file__).parents[3] / "docs" / "examples" / "car-wheelspeeds.toml"


def car_copy(tmp_path: Path, edit: dict[str, str] | None = None, dbc: str | None = None) -> Path:
    """The example car profile and DBC copied to ``tmp_path``, with text replacements."""
    text = CAR_PROFILE.read_text()
    for old, new in (edit or {}).items():
        assert old in text
        text = text.replace(old, new)
    (tmp_path / "car-wheelspeeds.dbc").write_text(
        dbc if dbc is not None else CAR_PROFILE.with_suffix(".dbc").read_text()
    )
    path = tmp_path / "car.toml"
    path.write_text(text)
    return path


def test_the_example_receive_only_profile_is_short_and_loads() -> None:
    lines = [line for line in CAR_PROFILE.read_text().splitlines() if line.split("#")[0].strip()]
    assert len(lines) <= 20
    profile = load_profile(CAR_PROFILE)
    assert profile.control is None and profile.warnings == ()
    assert profile.feedback.max_plausible_speed_m_s == 70.0
    assert profile.host_rx_ids == (0x1A0,)
    with pytest.raises(
        ConfigError,
        match=r"receive-only: driving \(joyunit drive, joyunit sim, navigate\) needs \[command\]",
    ):
        _ = profile.limits


def test_strict_dbc_rejects_the_vehicle_dbc_with_a_hint(tmp_path: Path) -> None:
    path = car_copy(tmp_path, {"strict = false": "strict = true"})
    with pytest.raises(ConfigError, match="strict = false"):
        load_profile(path)


def test_control_tables_come_together(tmp_path: Path) -> None:
    source = (PROFILES_DIR / "joyunit-x.toml").read_text()
    shutil.copy(PROFILES_DIR / "joyunit-x.dbc", tmp_path / "joyunit-x.dbc")
    head, status = source.split("[status]", 1)
    _, rest = status.split("[battery]", 1)
    path = tmp_path / "p.toml"
    path.write_text(head + "[battery]" + rest)
    with pytest.raises(ConfigError, match=r"missing \[status\]"):
        load_profile(path)


def test_receive_only_profile_serves_no_drive_or_sim() -> None:
    for command in ("drive", "sim"):
        result = CliRunner().invoke(
            joyunit,
            [
                *(command, "--profile", str(CAR_PROFILE), "--interface", "virtual"),
                *("--channel", unique_channel(), "--duration", "0.1"),
            ],
            standalone_mode=False,
        )
        assert isinstance(result.exception, ConfigError), result.output
        assert f"joyunit {command} needs [command], [status], [limits]" in str(result.exception)


def test_plausible_speed_is_required_without_limits(tmp_path: Path) -> None:
    path = car_copy(tmp_path, {"max_plausible_speed_m_s = 70.0": ""})
    with pytest.raises(ConfigError, match=r"feedback\.max_plausible_speed_m_s: missing"):
        load_profile(path)
    chair = load_profile("joyunit-x")
    assert chair.feedback.max_plausible_speed_m_s == chair.limits.max_wheel_speed_m_s


@pytest.mark.parametrize(
    ("dbc_unit", "profile_unit", "outcome"),
    [("km/h", "m/s", "error"), ("furlong", "km/h", "warning"), ("KPH", "km/h", "ok")],
)
def test_dbc_unit_is_cross_checked(
    tmp_path: Path, dbc_unit: str, profile_unit: str, outcome: str
) -> None:
    dbc = CAR_PROFILE.with_suffix(".dbc").read_text().replace('"km/h"', f'"{dbc_unit}"')
    path = car_copy(tmp_path, {'unit = "km/h"': f'unit = "{profile_unit}"'}, dbc=dbc)
    if outcome == "error":
        with pytest.raises(ConfigError, match=r"is 'm/s' but the DBC gives signal 'WheelSpeedRL'"):
            load_profile(path)
        return
    warnings = load_profile(path).warnings
    assert any(f"'{dbc_unit}'" in w for w in warnings) == (outcome == "warning")


def test_wheel_radius_has_no_effect_with_linear_feedback(tmp_path: Path) -> None:
    path = car_copy(tmp_path, {"[geometry]\n": "[geometry]\nwheel_radius_m = 0.31\n"})
    profile = load_profile(path)
    assert any("wheel_radius_m has no effect" in w for w in profile.warnings)


def test_role_ids_must_be_unique_in_the_dbc(tmp_path: Path) -> None:
    dbc = CAR_PROFILE.with_suffix(".dbc").read_text()
    dbc = dbc.replace("BO_ 512 EngineData", "BO_ 416 EngineData")
    path = car_copy(tmp_path, dbc=dbc)
    with pytest.raises(ConfigError, match="shares ID 0x1a0 with EngineData"):
        load_profile(path)


def test_range_check_covers_only_the_used_signals() -> None:
    profile = load_profile("joyunit-x-wheelspeed")  # rear wheels used, [-300|300] rpm
    codec = ProfileCodec(profile)
    message = profile.feedback.message

    def frame(**values: float) -> can.Message:
        full = {s.name: 0.0 for s in message.signals} | values
        data = message.encode(full, scaling=True, strict=False)
        return can.Message(arbitration_id=message.frame_id, is_extended_id=True, data=data)

    decoded = codec.decode(frame(FrontLeftRpm=320.0, RearLeftRpm=10.0), 0, 0)
    assert isinstance(decoded, WheelFeedback) and decoded.speeds_rad_s is not None
    with pytest.raises(MalformedFrameError, match="RearLeftRpm"):
        codec.decode(frame(RearLeftRpm=320.0), 0, 0)


def test_extended_frame_with_the_feedback_number_is_another_id() -> None:
    profile = load_profile(CAR_PROFILE)
    codec = ProfileCodec(profile)
    msg = can.Message(arbitration_id=0x1A0, is_extended_id=True, data=bytes(8))
    assert (msg.arbitration_id, True) not in profile.all_keys
    with pytest.raises(MalformedFrameError, match="unknown frame ID"):
        codec.decode(msg, 0, 0)


@pytest.mark.parametrize("unit", ["m/s", "mm/s", "km/h", "rad/s", "rpm"])
def test_every_feedback_speed_unit_decodes_to_wheel_rotation(tmp_path: Path, unit: str) -> None:
    source = PROFILES_DIR / "joyunit-x-wheelspeed.toml"
    text = source.read_text()
    assert 'unit = "rpm"' in text
    (tmp_path / "p.toml").write_text(text.replace('unit = "rpm"', f'unit = "{unit}"'))
    dbc = (PROFILES_DIR / "joyunit-x-wheelspeed.dbc").read_text().replace('"rpm"', '""')
    (tmp_path / "joyunit-x-wheelspeed.dbc").write_text(dbc)
    profile = load_profile(tmp_path / "p.toml")
    codec = ProfileCodec(profile)
    radius = profile.geometry.wheel_radius_m
    per_unit_rad_s = {
        "m/s": 1 / radius,
        "mm/s": 1e-3 / radius,
        "km/h": 1 / 3.6 / radius,
        "rad/s": 1.0,
        "rpm": math.tau / 60,
    }
    rad_s = (
        100.0 * per_unit_rad_s[unit]
    )  # the signal reads 100 of the unit (within range, 1e-4 resolution)
    frame = codec.encode_feedback_speeds(rad_s, -rad_s)
    raw = profile.feedback.message.decode(frame.data)
    assert abs(raw["RearLeftRpm"]) == pytest.approx(100.0, abs=0.01)
    decoded = codec.decode(frame, 0, 0)
    assert isinstance(decoded, WheelFeedback) and decoded.speeds_rad_s is not None
    assert decoded.speeds_rad_s == pytest.approx((rad_s, -rad_s), rel=1e-3)


def test_receive_only_profile_serves_monitor_and_record(tmp_path: Path) -> None:
    for args in (["monitor"], ["record", str(tmp_path / "cap.log")]):
        result = CliRunner().invoke(
            joyunit,
            [
                *args,
                *("--profile", str(CAR_PROFILE), "--interface", "virtual"),
                *("--channel", unique_channel(), "--duration", "0.3"),
            ],
        )
        assert result.exit_code == 0, (args, result.output)
    assert (tmp_path / "cap.log").exists()
