from __future__ import annotations

import pytest

from robotstack.drivers.zed2.modes import (
    MODES,
    get_mode,
    mode_for_eye_size,
    mode_for_frame_size,
    parse_mode,
    resolve_fps,
)
from robotstack.errors import ConfigError


def test_mode_table_matches_the_camera() -> None:
    table = {m.name: (m.width, m.height, m.fps) for m in MODES.values()}
    assert table == {
        "HD2K": (4416, 1242, (15,)),
        "HD1080": (3840, 1080, (15, 30)),
        "HD720": (2560, 720, (15, 30, 60)),
        "VGA": (1344, 376, (15, 30, 60, 100)),
    }
    assert MODES["HD720"].eye_size == (1280, 720)


def test_modes_by_name_and_size() -> None:
    assert get_mode("hd720") is MODES["HD720"]
    assert parse_mode("2560x720") is MODES["HD720"]
    assert parse_mode("672x376") is MODES["VGA"]
    assert mode_for_frame_size(3840, 1080) is MODES["HD1080"]
    assert mode_for_eye_size(2208, 1242) is MODES["HD2K"]
    assert mode_for_frame_size(640, 480) is None


def test_unknown_mode_is_rejected_with_the_list() -> None:
    with pytest.raises(ConfigError, match=r"unknown mode 'HD4K'.*HD720 2560x720 @ 15/30/60"):
        get_mode("HD4K")
    with pytest.raises(ConfigError, match="no mode has size 1920x1200"):
        parse_mode("1920x1200")
    with pytest.raises(ConfigError, match="bad size"):
        parse_mode("axb")


def test_size_snaps_to_the_nearest_mode() -> None:
    assert parse_mode("1280x800", snap=True) is MODES["HD720"]
    assert parse_mode("4400x1240", snap=True) is MODES["HD2K"]


def test_fps_reject_or_snap() -> None:
    with pytest.raises(ConfigError, match=r"HD2K does not run at 30 fps \(supported: 15"):
        resolve_fps(MODES["HD2K"], 30)
    assert resolve_fps(MODES["HD720"], 60) == 60
    assert resolve_fps(MODES["HD720"], 25, snap=True) == 30
    assert resolve_fps(MODES["VGA"], 85, snap=True) == 100
    assert resolve_fps(MODES["HD1080"], 22.5, snap=True) == 15  # a tie goes to the lower rate
