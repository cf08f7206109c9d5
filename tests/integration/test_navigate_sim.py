"""``navigate`` end to end in the simulator: a tiny visual map of the office (built from rendered
frames at true poses), the Joy Unit simulator on a virtual bus, the chair's own camera rendering
where the chair is.

- Closed loop on a manual clock (control 50 Hz, camera 5 Hz, real rendering, front end and
  visual localization): the chair localizes, follows the keyframe line and stays on it.
- The CLI on the real clock: runs, records MCAP, prints the summary; SIGTERM stops it with the
  fast ramp and exit status 0.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from sim_maps import posed_route_map, write_sim_config

from robotstack.cli.navigate import navigate
from robotstack.clock import ManualClock
from robotstack.runtime.assembly import build_runtime
from robotstack.runtime.navigator import NavState
from robotstack.runtime.robot_config import load_robot_config

pytestmark = pytest.mark.slow  # renders and localizes real frames: ~30-60 s on a busy machine
PERIOD_NS = 20_000_000
ROUTE = "quick"  # the office's quick route; the map covers its first 4.8 m
MAP_LENGTH_M = 4.8


@pytest.fixture(scope="module")
def map_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    directory = tmp_path_factory.mktemp("nav-map")
    posed_route_map(directory / "map1.map", route_name=ROUTE, length_m=MAP_LENGTH_M)
    return directory


def test_closed_loop_follows_the_keyframe_line(map_dir: Path) -> None:
    clock = ManualClock(10**9)
    cfg = load_robot_config(write_sim_config(map_dir, route=ROUTE, name="sim-test"), environ={})
    runtime = build_runtime(cfg, clock)
    simulator = runtime.drive.simulator
    assert simulator is not None
    line = runtime.navigator.follower.line
    states = []
    off_line_m = []
    try:
        for cycle in range(12 * 50):  # 12 s of simulated time
            clock.advance(PERIOD_NS)
            states.append(runtime.control.step(clock.now_ns()).state)
            if cycle % 10 == 0:
                runtime.localization.step()
            truth = simulator.ground_truth
            progress = runtime.navigator.follower.progress_m
            off_line_m.append(
                line.project(truth.x, truth.y, from_s_m=progress, window_m=2.0).distance_m
            )
            if runtime.stop_reason is not None:
                break
    finally:
        summary = runtime.close()
    assert summary.faults == []
    assert states.count(NavState.FOLLOWING) > 100, summary.states
    assert runtime.navigator.follower.progress_m > 2.0
    assert max(off_line_m) < 0.3
    assert summary.selections > 10


def test_cli_runs_records_and_reports(map_dir: Path, tmp_path: Path) -> None:
    config = write_sim_config(map_dir, route=ROUTE, name="sim-test", max_pose_age_s=3.0)
    record = tmp_path / "run.mcap"
    result = CliRunner().invoke(
        navigate,
        ["--config", str(config), "--duration", "4", "--record", str(record)],
        catch_exceptions=False,
    )
    assert result.exit_code == 0, result.output
    assert "duration 4 s reached" in result.output
    assert "control cycles" in result.output and "faults" in result.output
    assert record.stat().st_size > 1000
    # the runtime's threads (control, camera, CAN receive) all record, and still no log time is
    # written below the one before it; the file is dated and describes its run
    with record.open("rb") as handle:
        reader = make_reader(handle)
        rows = [(c.topic, m.log_time) for _, c, m in reader.iter_messages(log_time_order=False)]
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = {a.name for a in reader.iter_attachments()}
    log_times = [t for _, t in rows]
    can_times = [t for topic, t in rows if topic == "/can/frames"]
    assert log_times == sorted(log_times) and len(can_times) > 100
    assert can_times == sorted(can_times)
    assert log_times[0] >= int(metadata["time"]["wall_start_ns"]) > 1_600_000_000 * 10**9
    assert {"robot-config.json", config.name} <= attachments
    assert len(metadata["maps"]["map1.sha256"]) == 64
    assert {"/tf_static", "/scene", "/map/map1/points"} <= {topic for topic, _ in rows}


def test_sigterm_ramps_down_and_exits(map_dir: Path) -> None:
    config = write_sim_config(map_dir, route=ROUTE, name="sim-test")
    process = subprocess.Popen(
        [sys.executable, "-m", "robotstack", "navigate", "--config", str(config)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "COLUMNS": "200"},
    )
    try:
        assert process.stdout is not None
        started = time.monotonic()
        for text in process.stdout:
            if text.startswith("navigating"):
                break
            assert time.monotonic() - started < 120, "navigate did not start"
        time.sleep(2.0)  # the loops are running
        process.send_signal(signal.SIGTERM)
        output, _ = process.communicate(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 0, output
    assert "signal SIGTERM" in output
