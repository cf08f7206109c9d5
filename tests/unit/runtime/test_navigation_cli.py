"""``robotstack navigate``: configuration errors name the key and the file; the status line
states what holds the chair; the summary lists faults."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest
from click.testing import CliRunner
from navigation_scripted import write_config

from robotstack.cli.navigate import navigate, status_text, stop_runtime_on_signals, summary_table
from robotstack.errors import ConfigError
from robotstack.runtime.run_status import RunSummary, StatusSnapshot


def _invoke(*args: str) -> BaseException | None:
    result = CliRunner().invoke(navigate, list(args))
    return result.exception


def test_a_bad_override_names_the_key(tmp_path: Path) -> None:
    config = write_config(tmp_path)
    error = _invoke("--config", str(config), "--set", "control.rate_hz=fast")
    assert isinstance(error, ConfigError) and "control.rate_hz" in str(error)


def test_an_unknown_key_names_the_file(tmp_path: Path) -> None:
    config = write_config(tmp_path, extra="sped = 3\n")
    error = _invoke("--config", str(config))
    assert isinstance(error, ConfigError)
    assert "robot.toml" in str(error) and "control.sped" in str(error)


def test_a_control_period_beyond_the_command_timeout_is_refused(tmp_path: Path) -> None:
    config = write_config(tmp_path)
    error = _invoke("--config", str(config), "--set", "control.rate_hz=1.5")
    assert isinstance(error, ConfigError) and "control.rate_hz" in str(error)


def test_a_zenoh_config_that_scouts_multicast_is_refused_naming_the_file(tmp_path: Path) -> None:
    pytest.importorskip("zenoh")
    config = write_config(tmp_path)
    zenoh_config = tmp_path / "lab.json5"
    zenoh_config.write_text("{ scouting: { multicast: { enabled: true } } }")
    error = _invoke("--config", str(config), "--zenoh", "--zenoh-config", str(zenoh_config))
    assert isinstance(error, ConfigError)
    assert "lab.json5: scouting.multicast.enabled" in str(error)


def _status(**changes: object) -> StatusSnapshot:
    values: dict[str, object] = {
        "stamp_ns": 0,
        "state": "following",
        "reason": "following",
        "selected": "map2",
        "valid": ("map1", "map2"),
        "selection_status": "selected",
        "commanded": (0.4, -0.1),
        "sent": (0.35, -0.05),
        "enabled": True,
        "localization_hz": 9.5,
        "frames": 10,
        "fault": None,
        "camera": "running",
        "cycles": 100,
        "late_max_ms": 0.4,
        "progress_m": 3.0,
        "remaining_m": 7.0,
    }
    values.update(changes)
    return StatusSnapshot(**values)  # type: ignore[arg-type]


def test_status_line_shows_map_valid_set_speeds_rate() -> None:
    text = status_text(_status()).plain
    assert "following" in text and "map map2 valid {map1,map2}" in text
    assert "v +0.40/+0.35 m/s" in text and "loc  9.5 Hz" in text and "3.0/10.0 m" in text


@pytest.mark.parametrize(
    ("state", "reason", "fault"),
    [
        ("pose_stale", "last valid selection 0.42 s old", None),
        ("fault", "drive reports fault 0x4", "drive reports fault 0x4"),
    ],
)
def test_status_line_states_why_the_chair_stands(state: str, reason: str, fault: str) -> None:
    text = status_text(_status(state=state, reason=reason, fault=fault)).plain
    assert text.startswith(state) and reason[:40] in text
    assert ("FAULT" in text) == (fault is not None)


def test_summary_lists_faults() -> None:
    summary = RunSummary("signal SIGINT", 10, 2, 1, 9, {"following": 1}, ["CAN bus-off"], "running")
    table = summary_table(summary)
    cells = [str(cell) for column in table.columns for cell in column._cells]
    assert "signal SIGINT" in cells and "CAN bus-off" in cells


def test_summary_and_status_show_recording_drops_and_localization_latency() -> None:
    summary = RunSummary(
        "closed",
        10,
        2,
        1,
        9,
        {"following": 1},
        [],
        "running",
        localization_latency_ms={"p50": 231.2, "p99": 917.5, "max": 990.0},
        frames_skipped=3,
        recording_drops={"image": 5, "can_frame": 2},
        recording_error="recorder failed on image: OSError: disk full",
    )
    table = summary_table(summary)
    cells = [str(cell) for column in table.columns for cell in column._cells]
    assert "p50 231 ms  p99 918 ms  (3 frames skipped)" in cells
    assert "dropped can_frame 2, image 5; recorder failed on image: OSError: disk full" in cells
    assert "rec dropped 7" in status_text(_status(recording_dropped=7)).plain
    assert "rec dropped" not in status_text(_status()).plain


def test_status_line_shows_the_imu_when_there_is_one() -> None:
    assert "imu" not in status_text(_status()).plain  # off
    assert "imu ok" in status_text(_status(imu="ok")).plain
    missing = "missing: no ZED sensor interface under /sys/class/hidraw"
    assert f"imu {missing}" in status_text(_status(imu=missing)).plain


def test_status_line_tells_how_to_reset_and_what_the_last_reset_did() -> None:
    text = status_text(_status(state="fault", fault="drive reports fault 0x4")).plain
    assert f"kill -USR1 {os.getpid()}" in text
    text = status_text(_status(reset="refused: no feedback from the drive for 0.300 s")).plain
    assert "reset refused: no feedback" in text


def test_sigusr1_asks_for_a_reset_and_the_handlers_are_restored() -> None:
    class Runtime:
        def __init__(self) -> None:
            self.resets = 0
            self.stops: list[str] = []

        def request_reset(self) -> None:
            self.resets += 1

        def request_stop(self, reason: str) -> None:
            self.stops.append(reason)

    runtime = Runtime()
    before = signal.getsignal(signal.SIGUSR1)
    with stop_runtime_on_signals(runtime):  # type: ignore[arg-type]
        os.kill(os.getpid(), signal.SIGUSR1)
        os.kill(os.getpid(), signal.SIGTERM)
    assert runtime.resets == 1 and runtime.stops == ["signal SIGTERM"]
    assert signal.getsignal(signal.SIGUSR1) == before


def test_a_deprecated_key_spelling_is_a_printed_warning(tmp_path: Path) -> None:
    config = write_config(tmp_path)
    result = CliRunner().invoke(
        navigate,
        [
            "--config",
            str(config),
            "--set",
            "follower.min_speed_mps=0.05",
            "--set",
            "control.rate_hz=1.5",
        ],
    )
    assert isinstance(result.exception, ConfigError)  # refused after loading, before running
    warning = "warning: --set: follower.min_speed_mps: deprecated spelling, read as follower."
    assert f"{warning}min_speed_m_s" in result.stderr
