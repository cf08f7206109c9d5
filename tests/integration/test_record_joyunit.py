"""``joyunit drive --record``: the MCAP file holds the raw CAN frames of both directions, the
wheel odometry, commands and the stop."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
from collections import Counter
from pathlib import Path

from click.testing import CliRunner
from mcap.reader import make_reader

from robotstack.cli.joyunit import joyunit
from robotstack.clock import MonotonicClock
from robotstack.drivers.joyunit import JoyUnitSimulator, load_profile
from robotstack.drivers.joyunit.bus import open_bus
from robotstack.drivers.joyunit.simulator import run_simulator
from robotstack.drivers.joyunit.virtual import unique_channel


def test_drive_record_writes_can_frames_odometry_and_commands(tmp_path: Path) -> None:
    profile = load_profile("joyunit-x")
    channel = unique_channel("record")
    clock = MonotonicClock()
    unit = open_bus(interface="virtual", channel=channel, ignore_config=True)
    sim = JoyUnitSimulator(bus=unit, profile=profile, start_ns=clock.now_ns())
    stop = threading.Event()
    thread = threading.Thread(target=run_simulator, args=(sim, clock, stop), daemon=True)
    thread.start()
    path = tmp_path / "drive.mcap"
    try:
        result = CliRunner().invoke(
            joyunit,
            [
                *("drive", "--interface", "virtual", "--v", "0.4", "--duration", "1.0"),
                *("--channel", channel, "--record", str(path)),
            ],
        )
    finally:
        stop.set()
        thread.join(timeout=2.0)
        unit.shutdown()
    assert result.exit_code == 0, result.output
    counts: Counter[str] = Counter()
    directions: Counter[str] = Counter()
    ids: dict[str, set[int]] = {"rx": set(), "tx": set()}
    diagnostics = []
    with path.open("rb") as handle:
        for _, channel_info, message in make_reader(handle).iter_messages():
            counts[channel_info.topic] += 1
            if channel_info.topic == "/can/frames":
                frame = json.loads(message.data)
                directions[frame["direction"]] += 1
                ids[frame["direction"]].add(frame["id"])
                if frame["direction"] == "rx":
                    assert frame["original_stamp_ns"] is not None
            elif channel_info.topic == "/diagnostics":
                diagnostics.append(message.data)
    # 50 Hz for 1 s: tens of commands out, feedback in; the disable frames are the last ones out
    assert directions["tx"] >= 20 and directions["rx"] >= 20
    assert ids["tx"] == {profile.command.message.frame_id}
    assert ids["rx"] <= set(profile.host_rx_ids)
    assert counts["/localizer/wheel-odometry/pose"] >= 10
    assert counts["/tf"] == counts["/localizer/wheel-odometry/pose"]
    assert counts["/cmd/commanded"] >= 5 and counts["/cmd/smoothed"] == counts["/cmd/commanded"]
    assert counts["/diagnostics"] == 1 and b"duration elapsed" in diagnostics[0]


def test_drive_live_view_starts_and_stops() -> None:
    result = CliRunner().invoke(
        joyunit,
        [
            *("drive", "--interface", "virtual", "--channel", unique_channel("live")),
            *("--v", "0.0", "--duration", "0.3", "--foxglove", "--foxglove-port", "0"),
        ],
    )
    # No unit on the bus: the watchdog latches, so drive exits 1 after closing the live view.
    assert result.exit_code == 1, result.output
    assert "Foxglove live view on ws://127.0.0.1:0" in result.output
    assert "stopped" in result.output


def test_a_busy_foxglove_port_is_one_error_line_before_the_bus_opens(tmp_path: Path) -> None:
    path = tmp_path / "drive.mcap"
    with socket.socket() as occupied:
        occupied.bind(("127.0.0.1", 0))
        occupied.listen()
        port = occupied.getsockname()[1]
        command = [sys.executable, "-m", "robotstack", "joyunit", "drive"]
        command += ["--interface", "virtual", "--channel", unique_channel("busy")]
        command += ["--duration", "0.3", "--record", str(path)]
        command += ["--foxglove", "--foxglove-port", str(port)]
        done = subprocess.run(command, capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 2, done.stderr
    assert done.stderr.startswith("error: --foxglove-port: cannot serve"), done.stderr
    assert f"127.0.0.1:{port}" in done.stderr and "Traceback" not in done.stderr
    assert "not properly shut down" not in done.stderr
    assert not path.exists()
