"""A car's CAN log through ``robotstack odometry``: calibration from a reference to within 1 % of
distance, per-wheel output, every python-can log format, loud rejection and errors that name the
file and line, outputs that never destroy what the user has."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
from click.testing import CliRunner, Result

from robotstack.cli.joyunit import joyunit
from robotstack.cli.odometry import odometry
from robotstack.clock import ManualClock
from robotstack.drivers.joyunit.calibration import (
    fit_umbmark,
    load_calibration,
    umbmark_end_position,
)
from robotstack.drivers.joyunit.logs import LOG_SUFFIXES, LogStats, read_log
from robotstack.drivers.joyunit.virtual import unique_channel
from robotstack.errors import ConfigError, InputError
from robotstack.localizer_contract import LocalizerContext, LocalizerSpec
from robotstack.plugins import PluginManager
from robotstack.tum import read_tum

CAR_PROFILE = Path(__file__).parents[3] / "docs" / "examples" / "car-wheelspeeds.toml"
PROFILE = str(CAR_PROFILE)


def run(*args: str) -> Result:
    return CliRunner().invoke(odometry, list(args), standalone_mode=False)


def end_error_share(trajectory: Path, truth: Path) -> float:
    """End position error over the path length of the truth."""
    est, gt = read_tum(trajectory), read_tum(truth)
    assert abs(int(est.stamps_ns[-1]) - int(gt.stamps_ns[-1])) < 1000  # µs stamps in the log
    length = float(np.sum(np.linalg.norm(np.diff(gt.positions(), axis=0), axis=1)))
    return float(np.linalg.norm(est.positions()[-1] - gt.positions()[-1])) / length


def test_calibrated_on_the_first_half_within_one_percent(car_drive: Any, tmp_path: Path) -> None:
    log = str(car_drive.log)
    raw, cal, calibrated = tmp_path / "raw.tum", tmp_path / "cal.toml", tmp_path / "cal.tum"
    result = run("--profile", PROFILE, "--log", log, "--log-channel", "can0", "--out", str(raw))
    assert result.exit_code == 0, result.output
    result = CliRunner().invoke(
        odometry,
        [
            *("calibrate", "--profile", PROFILE, "--log", log, "--log-channel", "can0"),
            *("--reference", str(car_drive.reference), "--to", f"{car_drive.mid_s}"),
            *("--out", str(cal)),
        ],
        standalone_mode=False,
    )
    assert result.exit_code == 0, result.output
    assert "position residual RMS" in result.output
    fitted = load_calibration(cal)
    assert fitted.track_multiplier == pytest.approx(1.025, abs=0.01)
    result = run(
        *("--profile", PROFILE, "--log", log, "--log-channel", "can0", "--out", str(calibrated)),
        *("--calibration", str(cal)),
    )
    assert result.exit_code == 0, result.output
    before = end_error_share(raw, car_drive.truth)
    after = end_error_share(calibrated, car_drive.truth)
    print(  # the figure docs/joyunit.md quotes (pytest -s)
        f"car drive {car_drive.distance_m:.0f} m: end error {100 * before:.1f} % of distance "
        f"uncalibrated, {100 * after:.2f} % calibrated on the first half"
    )
    assert car_drive.distance_m > 950
    assert before > 0.1
    assert after < 0.01


def test_wheels_csv_and_channel_report(car_drive: Any, tmp_path: Path) -> None:
    out, wheels = tmp_path / "t.tum", tmp_path / "w.csv"
    result = run("--profile", PROFILE, "--log", str(car_drive.log), "--out", str(out))
    assert result.exit_code == 0, result.output
    assert "channels: can0" in result.output and "(feedback 4996)" in result.output
    assert "WheelSpeeds (0x1a0) is on 2 channels (can0, can1)" in result.output
    assert "skipped 2 lines that are not candump frames (lines 11, 5002)" in result.output
    summary = next(line for line in result.output.splitlines() if " poses to " in line)
    assert "other ID" in summary and "malformed" not in summary
    result = run(
        *("--profile", PROFILE, "--log", str(car_drive.log), "--log-channel", "can0"),
        *("--out", str(tmp_path / "u.tum"), "--wheels", str(wheels)),
    )
    assert result.exit_code == 0, result.output
    rows = np.loadtxt(wheels, delimiter=",", skiprows=1)
    assert rows.shape == (4996, 6)
    assert np.all(np.diff(rows[:, 0]) > 0) and rows[0, 5] == 0 and rows[1:, 5].all()
    mean_distance = 0.5 * (rows[-1, 1] + rows[-1, 2])
    assert mean_distance == pytest.approx(car_drive.distance_m, rel=0.02)
    # Speeds are the travel of each interval over its duration.
    dt = np.diff(rows[:, 0])
    np.testing.assert_allclose(rows[1:, 3] * dt, np.diff(rows[:, 1]), atol=1e-5)


def test_too_many_rejected_samples_fail_loudly(car_drive: Any, tmp_path: Path) -> None:
    profile = tmp_path / "chair-limits.toml"
    text = CAR_PROFILE.read_text().replace(
        'dbc = "car-wheelspeeds.dbc"', f'dbc = "{CAR_PROFILE.with_suffix(".dbc")}"'
    )
    profile.write_text(
        text.replace("max_plausible_speed_m_s = 70.0", "max_plausible_speed_m_s = 1.4")
    )
    out = tmp_path / "t.tum"
    result = run("--profile", str(profile), "--log", str(car_drive.log), "--out", str(out))
    assert isinstance(result.exception, InputError)
    assert "plausibility gate rejected" in str(result.exception)
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["chair-limits.toml"]


def _frames(car_log: Path, count: int) -> list[can.Message]:
    frames = []
    for msg in read_log(car_log):
        if msg.channel == "can0" and msg.arbitration_id in (0x1A0, 0x200):
            msg.channel = 0
            frames.append(msg)
        if len(frames) == count:
            break
    return frames


@pytest.mark.parametrize("suffix", LOG_SUFFIXES)
def test_every_log_format_gives_the_same_odometry(
    car_drive: Any, tmp_path: Path, suffix: str
) -> None:
    frames = _frames(car_drive.log, 120)
    path = tmp_path / f"part{suffix}"
    with can.Logger(str(path)) as logger:
        for msg in frames:
            logger(msg)
    reference = tmp_path / "ref.log"
    with can.Logger(str(reference)) as logger:
        for msg in frames:
            logger(msg)
    # 29-bit frames of number 0x1A0 are among them: another ID, neither used nor replayed.
    assert any(msg.is_extended_id for msg in frames)
    feedback = sum(msg.arbitration_id == 0x1A0 and not msg.is_extended_id for msg in frames)
    assert 40 < feedback < 80
    ends = []
    for log in (reference, path):
        out = tmp_path / f"{log.name}.tum"
        result = run("--profile", PROFILE, "--log", str(log), "--out", str(out))
        assert result.exit_code == 0, (suffix, result.output)
        assert f"from {feedback} of 120 frames" in result.output
        ends.append(read_tum(out).positions()[-1])
    np.testing.assert_allclose(ends[1], ends[0], atol=1e-4)
    replay = CliRunner().invoke(
        joyunit,
        [
            *("replay", str(path), "--profile", PROFILE),
            *("--interface", "virtual", "--channel", unique_channel()),
        ],
    )
    assert replay.exit_code == 0, replay.output
    assert f"replayed {feedback} frames, skipped {120 - feedback}" in replay.output


@pytest.mark.parametrize(
    "stamp", ["nan", "inf", "1e300", "-inf", "9700000000"]
)  # 9.7e9 s: past int64 ns
def test_stamps_that_are_not_times_name_the_line(tmp_path: Path, stamp: str) -> None:
    log = tmp_path / "bad.log"
    log.write_text(
        "(1.000000) can0 1A0#0000000000000000\n"
        "(1.012000) can0 1A0#0000000000000000\n"
        f"({stamp}) can0 1A0#0000000000000000\n"
    )
    result = run("--profile", PROFILE, "--log", str(log), "--out", str(tmp_path / "t.tum"))
    assert isinstance(result.exception, InputError)
    assert f"{log}:line 3" in str(result.exception) and "not a time" in str(result.exception)
    assert not (tmp_path / "t.tum").exists()


def test_errors_are_one_line_with_exit_2(tmp_path: Path) -> None:
    log = tmp_path / "bad.log"
    log.write_text("(nan) can0 1A0#0000000000000000\n")
    process = subprocess.run(
        [
            *(sys.executable, "-m", "robotstack", "odometry", "--profile", PROFILE),
            *("--log", str(log), "--out", str(tmp_path / "t.tum")),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert process.returncode == 2
    assert process.stderr.strip().splitlines() == [
        f"error: {log}:line 1: stamp nan is not a time in seconds"
    ]


@pytest.mark.parametrize("suffix", [".blf", ".mf4", ".asc", ".trc"])
def test_garbage_logs_name_the_file(tmp_path: Path, suffix: str) -> None:
    log = tmp_path / f"garbage{suffix}"
    log.write_bytes(bytes(range(256)) * 40)
    for command, args in (
        (odometry, ["--profile", PROFILE, "--log", str(log), "--out", str(tmp_path / "t.tum")]),
        (
            joyunit,
            [
                "replay",
                str(log),
                "--profile",
                PROFILE,
                "--interface",
                "virtual",
                "--channel",
                unique_channel(),
            ],
        ),
    ):
        result = CliRunner().invoke(command, args, standalone_mode=False)
        assert isinstance(result.exception, InputError), (suffix, result.exception)
        assert str(log) in str(result.exception)
    assert not (tmp_path / "t.tum").exists()


def _write_blf(path: Path) -> bytes:
    with can.Logger(str(path)) as logger:  # type: ignore[abstract]
        logger.on_message_received(can.Message(timestamp=1.0, arbitration_id=0x1A0, data=b"\0" * 8))
    return path.read_bytes()


@pytest.mark.parametrize("offset", [4, 144 + 8])  # the file header's size, an object's size
def test_a_blf_stating_a_huge_size_reads_in_bounded_memory(tmp_path: Path, offset: int) -> None:
    """A damaged size field in a BLF is read as it stands by python-can, and Python allocates
    what is asked for: 4 GB for 0xffffffff (found by test_fuzz_recordings)."""
    import tracemalloc

    log = tmp_path / "huge.blf"
    data = bytearray(_write_blf(log))
    data[offset : offset + 4] = b"\xff\xff\xff\x7f"
    log.write_bytes(bytes(data))
    tracemalloc.start()
    try:
        assert len(list(read_log(log))) <= 1  # the size runs past the end of the file
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert peak < 16 * 2**20


def test_a_log_with_a_sparse_tail_reads_in_bounded_memory(tmp_path: Path) -> None:
    """A candump log whose tail is 64 MB without a newline (a sparse file: zeros) is read in
    bounded memory, the tail skipped as one line that is not a frame (a 1 GB one took 2.2 GB
    RSS: the reader held the whole line)."""
    import tracemalloc

    log = tmp_path / "sparse.log"
    log.write_text("(1.000000) can0 1A0#0000000000000000\n(1.012000) can0 1A0#0000000000000000\n")
    with log.open("r+b") as handle:
        handle.truncate(64 * 2**20)
    stats = LogStats()
    tracemalloc.start()
    try:
        frames = list(read_log(log, stats))
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert len(frames) == 2 and stats.bad_lines == 1 and stats.bad_line_numbers == [3]
    assert peak < 4 * 2**20


def assert_one_error_line(log: Path, tmp_path: Path, start: str) -> None:
    """``robotstack odometry`` on ``log`` exits 2 with one stderr line that begins ``start``."""
    process = subprocess.run(
        [
            *(sys.executable, "-m", "robotstack", "odometry", "--profile", PROFILE),
            *("--log", str(log), "--out", str(tmp_path / "t.tum")),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert process.returncode == 2
    lines = process.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(start), lines


def test_a_damaged_mf4_is_one_error_line(tmp_path: Path) -> None:
    """asammdf's reader that fails to open printed an 'Exception ignored' traceback from its
    __del__ after the error line (found by test_fuzz_recordings)."""
    pytest.importorskip("asammdf")
    log = tmp_path / "damaged.mf4"
    log.write_bytes(b"MDF     4.10    amdf8.8.\0\0\0" + bytes(range(200)))
    assert_one_error_line(log, tmp_path, f"error: {log}: cannot read log")


@pytest.mark.parametrize("offset", [40, 48, 56])  # a damaged zlib stream in the data block
def test_an_mf4_with_a_damaged_data_block_is_one_error_line(tmp_path: Path, offset: int) -> None:
    """asammdf raised OverflowError or its zlib backend's IsalError (neither was an InputError)
    and logged them with tracebacks to stderr (found by test_fuzz_recordings)."""
    pytest.importorskip("asammdf")
    log = tmp_path / "damaged.mf4"
    with can.Logger(str(log)) as logger:  # type: ignore[abstract]
        for i in range(10):
            logger.on_message_received(
                can.Message(timestamp=1.0 + i / 50, arbitration_id=0x1A0, data=bytes(8))
            )
    data = bytearray(log.read_bytes())
    block = data.index(b"##DZ")
    data[block + offset : block + offset + 8] = b"\xff" * 8
    log.write_bytes(bytes(data))
    assert_one_error_line(log, tmp_path, f"error: {log}: cannot read log")


def test_outputs_are_checked_first_and_never_replaced_silently(
    car_drive: Any, tmp_path: Path
) -> None:
    regular = tmp_path / "file"
    regular.write_text("")
    result = run("--profile", PROFILE, "--log", "missing.log", "--out", str(regular / "t.tum"))
    assert isinstance(result.exception, InputError) and "missing.log" in str(result.exception)
    result = run("--profile", PROFILE, "--log", str(car_drive.log), "--out", str(regular / "t.tum"))
    assert isinstance(result.exception, ConfigError) and "is not a folder" in str(result.exception)
    out = tmp_path / "t.tum"
    out.write_text("mine")
    result = run("--profile", PROFILE, "--log", str(car_drive.log), "--out", str(out))
    assert isinstance(result.exception, ConfigError) and "--force" in str(result.exception)
    assert out.read_text() == "mine"
    result = run("--profile", PROFILE, "--log", str(car_drive.log), "--out", str(out), "--force")
    assert result.exit_code == 0 and len(read_tum(out)) > 1000
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "t.tum"]


def test_record_refuses_an_existing_file_unless_forced(tmp_path: Path) -> None:
    path = tmp_path / "cap.log"
    path.write_text("precious")
    args = ["record", str(path), "--interface", "virtual", "--channel", unique_channel()]
    result = CliRunner().invoke(joyunit, [*args, "--duration", "0.05"], standalone_mode=False)
    assert isinstance(result.exception, ConfigError) and path.read_text() == "precious"
    result = CliRunner().invoke(joyunit, [*args, "--duration", "0.05", "--force"])
    assert result.exit_code == 0, result.output
    assert path.read_text() == "" and [p.name for p in tmp_path.iterdir()] == ["cap.log"]


def test_umbmark_recovers_the_wheel_and_track_ratios(tmp_path: Path) -> None:
    truth = (0.996, 1.004, 1.03)
    side, track = 4.0, 0.56
    cw = umbmark_end_position(side, track, clockwise=True, true_scale=truth)
    ccw = umbmark_end_position(side, track, clockwise=False, true_scale=truth)
    assert math.hypot(*cw) > 0.1 and math.hypot(*ccw) > 0.1
    fit = fit_umbmark(side, track, [cw, (cw[0] + 0.01, cw[1])], [ccw, (ccw[0] - 0.01, ccw[1])])
    assert fit.ratios == pytest.approx(truth, abs=2e-3)
    out = tmp_path / "cal.toml"
    result = CliRunner().invoke(
        odometry,
        [
            *("calibrate", "--umbmark", "--profile", "joyunit-x", "--side", "4"),
            *("--cw", f"{cw[0]},{cw[1]}", "--ccw", f"{ccw[0]},{ccw[1]}", "--out", str(out)),
        ],
        standalone_mode=False,
    )
    assert result.exit_code == 0, result.output
    assert load_calibration(out).values() == pytest.approx(truth, abs=1e-4)


def test_calibration_reaches_the_localizer_and_flags_override(tmp_path: Path) -> None:
    cal = tmp_path / "cal.toml"
    cal.write_text("[calibration]\nleft_radius_multiplier = 1.01\ntrack_multiplier = 1.02\n")
    localizer = PluginManager(autoload=False).create_localizer(
        LocalizerSpec(
            name="odo",
            plugin="wheel-odometry",
            options={"calibration": "cal.toml", "track_multiplier": 1.05},
            base_dir=tmp_path,
        ),
        LocalizerContext(clock=ManualClock()),
    )
    geometry = localizer.odometry.geometry  # type: ignore[attr-defined]
    assert (geometry.left_radius_multiplier, geometry.right_radius_multiplier) == (1.01, 1.0)
    assert geometry.track_multiplier == 1.05
    cal.write_text("[calibration]\nleft_radius_multiplier = 2.0\n")
    with pytest.raises(ConfigError, match=r"cal\.toml: calibration\.left_radius_multiplier"):
        load_calibration(cal)


def test_calibrate_names_a_reference_outside_the_interval(car_drive: Any, tmp_path: Path) -> None:
    result = CliRunner().invoke(
        odometry,
        [
            *("calibrate", "--profile", PROFILE, "--log", str(car_drive.log)),
            *("--reference", str(car_drive.reference), "--from", f"{car_drive.mid_s + 10}"),
            *("--out", str(tmp_path / "cal.toml")),
        ],
        standalone_mode=False,
    )
    assert isinstance(result.exception, InputError)
    assert "does not overlap the log in the chosen interval" in str(result.exception)
    assert not (tmp_path / "cal.toml").exists()


def test_the_log_is_never_an_output(car_drive: Any) -> None:
    log = str(car_drive.log)
    result = run("--profile", PROFILE, "--log", log, "--out", log, "--force")
    assert isinstance(result.exception, InputError) and "different files" in str(result.exception)
