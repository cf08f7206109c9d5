"""The joyunit and odometry commands: recorded logs to TUM, drive against an in-process
simulator, and the simulator process ending cleanly on SIGTERM/SIGINT."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
from pathlib import Path

import can
import pytest
from click.testing import CliRunner

from robotstack.cli.joyunit import build_driver, joyunit
from robotstack.cli.odometry import odometry
from robotstack.clock import ManualClock, MonotonicClock
from robotstack.drivers.joyunit import JoyUnitSimulator, load_profile, open_bus
from robotstack.drivers.joyunit.simulator import run_simulator
from robotstack.drivers.joyunit.virtual import unique_channel, virtual_bus_pair
from robotstack.tum import read_tum


def record_drive(profile_name: str, path: Path) -> tuple[float, float, int]:
    """Drive 6 s on a virtual bus, logging every frame (plus foreign traffic) to ``path``.

    Returns the driver's final odometry (x, y) and the number of foreign frames written."""
    profile = load_profile(profile_name)
    clock = ManualClock(1_000_000_000)
    host, unit = virtual_bus_pair()
    sim = JoyUnitSimulator(bus=unit, profile=profile, start_ns=clock.now_ns())
    driver = build_driver(bus=host, profile=profile, clock=clock)
    logger = can.Logger(str(path))
    foreign = 0
    original = driver.on_message_received

    def tap(msg: can.Message) -> None:
        nonlocal foreign
        msg.channel = "can0"
        logger(msg)
        # A real vehicle bus: other IDs, odd lengths, another channel.
        logger(
            can.Message(
                timestamp=msg.timestamp, arbitration_id=0x3A5, data=b"\x01\x02\x03", channel="can0"
            )
        )
        logger(
            can.Message(
                timestamp=msg.timestamp,
                arbitration_id=msg.arbitration_id,
                is_extended_id=msg.is_extended_id,
                data=bytes(8),
                channel="can1",
            )
        )
        foreign += 2
        original(msg)

    driver.on_message_received = tap  # type: ignore[method-assign]
    try:
        for i in range(300):
            driver.set_velocity(0.7, 0.3 if i > 100 else 0.0)
            now = clock.advance(driver.period_ns)
            sim.step(now)
            driver.tick(now)
    finally:
        logger.stop()
        driver.close()
        unit.shutdown()
    pose = driver.odometry.pose
    return pose.x, pose.y, foreign


@pytest.mark.parametrize(
    ("profile_name", "suffix"),
    [("joyunit-x", ".log"), ("joyunit-x-wheelspeed", ".asc"), ("joyunit-x", ".blf")],
)
def test_odometry_from_log_matches_live_odometry(
    tmp_path: Path, profile_name: str, suffix: str
) -> None:
    log = tmp_path / f"drive{suffix}"
    x, y, _ = record_drive(profile_name, log)
    out = tmp_path / "traj.tum"
    # candump logs name channels; ASC and BLF number them (python-can reads them 0-based).
    channel = "can0" if suffix == ".log" else "0"
    result = CliRunner().invoke(
        odometry,
        ["--profile", profile_name, "--log", str(log), "--out", str(out), "--log-channel", channel],
    )
    assert result.exit_code == 0, result.output
    assert "other ID" in result.output and "other channel" in result.output
    trajectory = read_tum(out)
    last = trajectory.poses2d()[-1]
    assert x > 2.0
    assert abs(last.x - x) < 0.01 and abs(last.y - y) < 0.01
    assert len(trajectory) > 100


def test_odometry_log_errors_name_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "x.csv"
    bad.write_text("nothing")
    result = CliRunner().invoke(
        odometry, ["--log", str(bad), "--out", str(tmp_path / "t.tum")], standalone_mode=False
    )
    assert result.exception is not None and "x.csv" in str(result.exception)
    empty = tmp_path / "empty.log"
    empty.write_text("(0.000000) can0 123#0011\n")
    result = CliRunner().invoke(
        odometry, ["--log", str(empty), "--out", str(tmp_path / "t.tum")], standalone_mode=False
    )
    assert result.exception is not None and "no WheelEncoders frames" in str(result.exception)


def test_drive_command_against_simulator_thread() -> None:
    profile = load_profile("joyunit-x")
    channel = unique_channel()
    clock = MonotonicClock()
    unit = open_bus(interface="virtual", channel=channel, ignore_config=True)
    sim = JoyUnitSimulator(bus=unit, profile=profile, start_ns=clock.now_ns())
    stop = threading.Event()
    thread = threading.Thread(target=run_simulator, args=(sim, clock, stop), daemon=True)
    thread.start()
    try:
        result = CliRunner().invoke(
            joyunit,
            [
                "drive",
                "--interface",
                "virtual",
                "--channel",
                channel,
                "--v",
                "0.4",
                "--duration",
                "1.5",
            ],
        )
    finally:
        stop.set()
        thread.join(timeout=2.0)
        unit.shutdown()
    assert result.exit_code == 0, result.output
    assert "stopped (duration elapsed)" in result.output
    assert sim.ground_truth.x > 0.1
    assert not sim.host_control  # the disable frame arrived


def test_drive_without_a_unit_latches_and_stops() -> None:
    result = CliRunner().invoke(
        joyunit,
        [
            "drive",
            "--interface",
            "virtual",
            "--channel",
            unique_channel(),
            "--v",
            "0.4",
            "--duration",
            "5",
        ],
    )
    assert result.exit_code == 1, result.output
    assert "fault: no feedback from the drive" in result.output
    assert "error: the drive stopped on a latched fault" in result.output


def test_build_driver_uses_profile_limits() -> None:
    profile = load_profile("joyunit-x-wheelspeed")
    host, unit = virtual_bus_pair()
    driver = build_driver(bus=host, profile=profile, clock=ManualClock(), rate_hz=100)
    try:
        assert driver.period_ns == 10_000_000
    finally:
        driver.close()
        unit.shutdown()


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_sim_process_exits_cleanly_on_signal(signum: signal.Signals) -> None:
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "robotstack",
            "joyunit",
            "sim",
            "--interface",
            "virtual",
            "--channel",
            "x",
        ],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert process.stderr is not None
        first = process.stderr.readline()
        assert "simulating joyunit-x" in first
        process.send_signal(signum)
        _, rest = process.communicate(timeout=20)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 0, rest
    assert "simulator stopped" in rest


class SimThread:
    """The simulator peer in a thread on a fresh virtual channel, in real time."""

    def __init__(self, profile_name: str = "joyunit-x") -> None:
        self.channel = unique_channel()
        clock = MonotonicClock()
        self.bus = open_bus(interface="virtual", channel=self.channel, ignore_config=True)
        self.sim = JoyUnitSimulator(
            bus=self.bus, profile=load_profile(profile_name), start_ns=clock.now_ns()
        )
        self.stop = threading.Event()
        self.thread = threading.Thread(
            target=run_simulator, args=(self.sim, clock, self.stop), daemon=True
        )

    def __enter__(self) -> SimThread:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(timeout=2.0)
        self.bus.shutdown()


def test_monitor_shows_decoded_frames() -> None:
    with SimThread() as peer:
        result = CliRunner().invoke(
            joyunit,
            ["monitor", "--interface", "virtual", "--channel", peer.channel, "--duration", "0.8"],
        )
    assert result.exit_code == 0, result.output
    assert "joyunit monitor" in result.output and "bus load" in result.output
    assert "battery (V)" in result.output and "25.20" in result.output


def test_record_then_replay(tmp_path: Path) -> None:
    log = tmp_path / "rec.log"
    with SimThread() as peer:
        result = CliRunner().invoke(
            joyunit,
            [
                "record",
                str(log),
                "--interface",
                "virtual",
                "--channel",
                peer.channel,
                "--duration",
                "0.5",
            ],
        )
    assert result.exit_code == 0, result.output
    recorded = list(can.LogReader(str(log)))
    assert len(recorded) > 10
    channel = unique_channel()
    listener = open_bus(interface="virtual", channel=channel, ignore_config=True)
    try:
        result = CliRunner().invoke(
            joyunit, ["replay", str(log), "--interface", "virtual", "--channel", channel]
        )
        assert result.exit_code == 0, result.output
        received = []
        while (msg := listener.recv(0)) is not None:
            received.append(msg)
    finally:
        listener.shutdown()
    assert [m.arbitration_id for m in received] == [m.arbitration_id for m in recorded]
    assert f"replayed {len(recorded)} frames" in result.output


def test_drive_stops_on_sigterm() -> None:
    import os

    with SimThread() as peer:
        waiter = threading.Event()

        def send_sigterm_when_driving() -> None:
            # Only once drive's own handler is installed, so the test process is never killed.
            for _ in range(1000):
                handler = signal.getsignal(signal.SIGTERM)
                if callable(handler) and peer.sim.host_control:
                    os.kill(os.getpid(), signal.SIGTERM)
                    return
                waiter.wait(0.01)

        killer = threading.Thread(target=send_sigterm_when_driving, daemon=True)
        killer.start()
        result = CliRunner().invoke(
            joyunit,
            [
                "drive",
                "--interface",
                "virtual",
                "--channel",
                peer.channel,
                "--v",
                "0.5",
                "--duration",
                "20",
            ],
        )
        killer.join(timeout=5)
        driving_speed = peer.sim.wheel_speeds_m_s
    assert result.exit_code == 0, result.output
    assert "stopped (signal SIGTERM)" in result.output
    assert not peer.sim.host_control  # disable frames arrived
    assert driving_speed[0] < 0.05  # ramped down before the bus closed
