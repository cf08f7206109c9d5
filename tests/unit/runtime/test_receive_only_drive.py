"""``navigate``'s drive assembly refuses a receive-only profile, naming the missing tables."""

from __future__ import annotations

from pathlib import Path

import pytest
from navigation_scripted import write_config

from robotstack.clock import ManualClock
from robotstack.errors import ConfigError
from robotstack.runtime import assembly
from robotstack.runtime.robot_config import load_robot_config

CAR_PROFILE = Path(__file__).parents[3] / "docs" / "examples" / "car-wheelspeeds.toml"


def test_build_drive_refuses_a_receive_only_profile(tmp_path: Path) -> None:
    cfg = load_robot_config(
        write_config(tmp_path), environ={}, flags={"can": {"profile": str(CAR_PROFILE)}}
    )
    with pytest.raises(
        ConfigError, match=r"receive-only: .* needs \[command\], \[status\], \[limits\]"
    ):
        assembly.build_drive(cfg, ManualClock(10**9))
