"""The built-in ``wheel-odometry`` localizer plugin."""

from __future__ import annotations

from pathlib import Path

import pytest

from robotstack.clock import ManualClock
from robotstack.drivers.joyunit import WheelFeedback
from robotstack.drivers.joyunit.profile import PROFILES_DIR
from robotstack.errors import ConfigError, InputError
from robotstack.estimate import Status
from robotstack.geometry import Pose2D
from robotstack.localizer_contract import (
    WHEEL_ODOMETRY,
    Localizer,
    LocalizerContext,
    LocalizerKind,
    LocalizerSpec,
)
from robotstack.plugins import PluginManager

MODULUS = 1 << 16


def create(options: dict[str, object] | None = None, base_dir: Path = Path()) -> Localizer:
    manager = PluginManager(autoload=False)
    localizer = manager.create_localizer(
        LocalizerSpec(
            name="odo", plugin="wheel-odometry", options=options or {}, base_dir=base_dir
        ),
        LocalizerContext(clock=ManualClock()),
    )
    assert isinstance(localizer, Localizer)
    return localizer


def test_registered_as_builtin_interoceptive() -> None:
    plugin = PluginManager(autoload=False).localizer_plugins()["wheel-odometry"]
    assert plugin.kind is LocalizerKind.INTEROCEPTIVE
    assert plugin.inputs == (WHEEL_ODOMETRY,)


def test_integrates_samples_and_lists() -> None:
    localizer = create()
    assert localizer.frame == "odom" and localizer.name == "odo"
    first = localizer.update(0, {})
    assert first.status is Status.INITIALIZING
    step = 500  # 1.46 m/s at 50 Hz
    samples = [
        WheelFeedback(i * 20_000_000, counts=(i * step, i * step), count_modulus=MODULUS)
        for i in range(10)
    ]
    localizer.update(0, {WHEEL_ODOMETRY: samples[0]})
    estimate = localizer.update(180_000_000, {WHEEL_ODOMETRY: samples[1:]})
    assert estimate.ok and estimate.source == "odo" and estimate.stamp_ns == 180_000_000
    assert estimate.pose is not None and estimate.pose.x > 0.2 and estimate.pose.y == 0.0
    localizer.reset(Pose2D(1.0, 2.0, 0.0))
    assert localizer.update(0, {}).status is Status.INITIALIZING


def test_calibration_options_change_the_result() -> None:
    samples = [
        WheelFeedback(i * 20_000_000, counts=(i * 500, i * 500), count_modulus=MODULUS)
        for i in range(50)
    ]
    plain = create()
    curved = create({"right_radius_multiplier": 1.01})
    for s in samples:
        a = plain.update(s.stamp_ns, {WHEEL_ODOMETRY: s})
        b = curved.update(s.stamp_ns, {WHEEL_ODOMETRY: s})
    assert a.pose is not None and b.pose is not None
    assert a.pose.yaw == 0.0 and b.pose.yaw > 0.01


def test_profile_by_relative_path(tmp_path: Path) -> None:
    for suffix in (".toml", ".dbc"):
        name = f"joyunit-x-wheelspeed{suffix}"
        (tmp_path / name).write_bytes((PROFILES_DIR / name).read_bytes())
    localizer = create({"profile": "joyunit-x-wheelspeed.toml"}, base_dir=tmp_path)
    estimate = localizer.update(0, {WHEEL_ODOMETRY: WheelFeedback(0, speeds_rad_s=(1.0, 1.0))})
    assert estimate.status is Status.INITIALIZING


def test_bad_options_and_inputs() -> None:
    with pytest.raises(ConfigError, match="unknown option"):
        create({"radius": 0.3})
    with pytest.raises(ConfigError, match="track_multiplier"):
        create({"track_multiplier": 3.0})
    with pytest.raises(InputError, match="WheelFeedback"):
        create().update(0, {WHEEL_ODOMETRY: "not feedback"})
