"""Joy Unit driver and simulator as separate processes on the kernel's SocketCAN ``vcan0``.

The simulator runs in its own process for the whole module (``hil_sim_peer.py``: the project's
``JoyUnitSimulator`` stepped by ``run_simulator`` as ``robotstack joyunit sim`` does, which can
also be asked for its ground truth). Drivers run in the pytest process on their own sockets.
Independent peers this project did not write (can-utils' ``candump``, ``cansend``, ``cangen``,
iproute2's ``ip``) watch, inject, flood and break the bus. The first test runs ``robotstack
joyunit sim``, ``record``, ``monitor`` and ``drive`` as processes, as a user would.

Inside ``tools/hil-vm`` every Python process costs one to two minutes of imports and one Python
process stepping at 50 Hz takes most of an emulated CPU, so: the four CLI processes import at
once and are released in order (``hil_gated_cli.py``), the simulator peer imports meanwhile and
starts stepping only after them, and the profile's safety timeouts are scaled with the machine
(``hil_profile.py``).
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import itertools
import math
import os
import re
import shutil
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeAlias

import can
import pytest
from hil_profile import scaled_profile

from robotstack.cli.joyunit import build_driver
from robotstack.clock import NS_PER_S, MonotonicClock
from robotstack.drivers.joyunit.bus import open_bus
from robotstack.drivers.joyunit.driver import DISABLE_FRAMES, JoyUnitDriver, TickResult
from robotstack.drivers.joyunit.profile import Profile, load_profile
from robotstack.geometry import Pose2D, wrap_angle

# Fixture types live in tests/hil/conftest.py, which is not importable as a module.
CanUtils: TypeAlias = Any
HilTiming: TypeAlias = Any
Peer: TypeAlias = Any
VcanLink: TypeAlias = Any
SpawnPeer: TypeAlias = Callable[..., Any]

pytestmark = pytest.mark.hil

HERE = Path(__file__).resolve().parent
SIM_PEER = HERE / "hil_sim_peer.py"
GATED_CLI = HERE / "hil_gated_cli.py"
#: An ID no profile uses: markers for candump and the flood.
MARKER_ID = 0x7A0
FLOOD_ID = 0x7A5
CAN_SFF_MASK = 0x7FF
CAN_EFF_FLAG = 0x80000000
#: Safety-timeout factor inside tools/hil-vm (see ``profile_path``).
VM_SAFETY_SCALE = 50.0
POSE = r"x ([+-]?\d+\.\d+) (?:m )?y ([+-]?\d+\.\d+) (?:m )?yaw ([+-]?\d+\.\d+)"


# --------------------------------------------------------------------------- helpers


def flat(text: str) -> str:
    """``text`` with all whitespace runs as one space (rich wraps long lines)."""
    return " ".join(text.split())


def has_can_socket(pid: int) -> bool:
    """Whether process ``pid`` holds a socket (the CLI peers open none before their bus)."""
    fd_dir = Path(f"/proc/{pid}/fd")
    with contextlib.suppress(OSError):
        return any(os.readlink(fd).startswith("socket:") for fd in fd_dir.iterdir())
    return False


def cansend(
    can_utils: CanUtils, channel: str, frame_id: int, data: bytes, timing: HilTiming
) -> None:
    """One frame through can-utils' ``cansend``."""
    subprocess.run(
        [can_utils.cansend, channel, f"{frame_id:03X}#{data.hex().upper()}"],
        check=True,
        timeout=timing.timeout(10),
    )


def kernel_filter_ids(sock: socket.socket) -> set[int]:
    """Standard IDs the kernel's CAN_RAW_FILTER of ``sock`` passes (exact-match filters)."""
    raw = sock.getsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, 8 * 64)
    pairs = [struct.unpack_from("=II", raw, off) for off in range(0, len(raw), 8)]
    assert all(mask == CAN_SFF_MASK | CAN_EFF_FLAG for _, mask in pairs), pairs
    return {can_id for can_id, _ in pairs}


def interface_tx_packets(channel: str) -> int:
    """The kernel's transmit counter of ``channel`` (every frame any socket sent)."""
    return int(Path(f"/sys/class/net/{channel}/statistics/tx_packets").read_text())


def wheel_commands(profile: Profile, result: TickResult) -> tuple[float, float]:
    """The (left, right) wheel surface speeds (m/s) a tick result means."""
    half_track = profile.geometry.track_m / 2
    return (
        result.v_m_s - result.omega_rad_s * half_track,
        result.v_m_s + result.omega_rad_s * half_track,
    )


def check_odometry(
    odom: Pose2D, truth: Pose2D, timing: HilTiming, diagnostics: str, *, min_distance_m: float
) -> None:
    """Odometry against ground truth (2 cm + 2 % of the distance, 0.02 rad).

    A mismatch fails, in the VM too: late bursts of frames (stalls of the receiving process)
    keep their true stamps since the StampMapper fix, so their motion is no longer rejected.
    """
    distance_m = math.hypot(truth.x, truth.y)
    assert distance_m > (0.02 if timing.in_vm else min_distance_m), f"hardly moved: {truth}"
    ok = (
        odom.distance_to(truth) < 0.02 + 0.02 * distance_m
        and abs(wrap_angle(odom.yaw - truth.yaw)) < 0.02
    )
    assert ok, (odom, truth, diagnostics)


@dataclass
class SimPeer:
    """The module's simulator process (``hil_sim_peer.py``)."""

    peer: Peer

    def ground_truth(self) -> tuple[Pose2D, int]:
        """The simulator's ground-truth pose and its count of accepted commands."""
        self.peer.send_line("GT")
        match = self.peer.expect(r"^GT (\S+) (\S+) (\S+) (\d+) (\d+) (\d+) (\d+)$", seconds=10)
        x, y, yaw = (float(v) for v in match.groups()[:3])
        return Pose2D(x, y, yaw), int(match.group(4))

    def silent(self, on: bool) -> None:
        """Stop (True) or resume publishing feedback and status."""
        self.peer.send_line(f"SILENT {int(on)}")
        self.peer.expect(r"^OK$", seconds=10)

    def settled(self, timing: HilTiming) -> tuple[Pose2D, int]:
        """Ground truth once the simulated chair has stopped moving."""
        last, _ = self.ground_truth()
        deadline = time.monotonic() + timing.timeout(10)
        while time.monotonic() < deadline:
            pose, commands = self.ground_truth()
            if pose.distance_to(last) < 1e-5 and abs(wrap_angle(pose.yaw - last.yaw)) < 1e-5:
                return pose, commands
            last = pose
        pytest.fail("the simulated chair did not come to rest")


@dataclass
class CliPeers:
    """``robotstack joyunit`` processes, imported and waiting for their go (see the module doc)."""

    sim: Peer
    record: Peer
    monitor: Peer
    drive: Peer
    log: Path


@contextlib.contextmanager
def setpoints(driver: JoyUnitDriver, v_m_s: float, omega_rad_s: float) -> Iterator[None]:
    """Keep the setpoint (m/s, rad/s) fresh, as a runtime would, while inside."""
    stop = threading.Event()

    def refresh() -> None:
        while not stop.wait(0.05):
            driver.set_velocity(v_m_s, omega_rad_s)

    driver.set_velocity(v_m_s, omega_rad_s)
    thread = threading.Thread(target=refresh, name="setpoints", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def profile_path(tmp_path_factory: pytest.TempPathFactory, hil_timing: HilTiming) -> Path:
    """``joyunit-x`` with its safety timeouts scaled for this machine: x1 on a lab PC; in the VM
    x50 (watchdog 10 s), as five Python processes on two emulated CPUs starved the simulator
    of its 50 Hz for 4 s at a time (a x20 watchdog tripped)."""
    scale = VM_SAFETY_SCALE if hil_timing.in_vm else hil_timing.scale
    return scaled_profile(tmp_path_factory.mktemp("profile"), scale)


@pytest.fixture(scope="module")
def profile(profile_path: Path) -> Profile:
    return load_profile(profile_path)


@pytest.fixture(scope="module")
def sim_process(module_spawn_peer: SpawnPeer, vcan_channel: str, profile_path: Path) -> Peer:
    """The simulator process, importing (it waits for its go before touching the bus)."""
    return module_spawn_peer(
        [sys.executable, str(SIM_PEER), vcan_channel, str(profile_path)], name="sim", stdin=True
    )


@pytest.fixture(scope="module")
def sim(sim_process: Peer) -> Iterator[SimPeer]:
    """The simulator, running on the bus for the rest of the module (quit at its end)."""
    sim_process.expect(r"^LOADED$", seconds=15)
    sim_process.send_line("GO")
    sim_process.expect(r"^READY$", seconds=10)
    yield SimPeer(sim_process)
    sim_process.send_line("QUIT")
    sim_process.wait(seconds=10)


@pytest.fixture(scope="module")
def cli_peers(
    module_spawn_peer: SpawnPeer,
    vcan_channel: str,
    profile_path: Path,
    tmp_path_factory: pytest.TempPathFactory,
) -> CliPeers:
    """The four CLI processes, started now so that their imports overlap the other tests."""
    common = ["--profile", str(profile_path), "--interface", "socketcan", "--channel", vcan_channel]
    log = tmp_path_factory.mktemp("record") / "drive.log"

    def start(name: str, *args: str) -> Peer:
        return module_spawn_peer(
            [sys.executable, str(GATED_CLI), "joyunit", *args],
            name=name,
            stdin=True,
            env={"COLUMNS": "200"},
        )

    return CliPeers(
        sim=start("cli-sim", "sim", *common),
        record=start("cli-record", "record", *common, str(log)),
        monitor=start("cli-monitor", "monitor", *common),
        drive=start(
            "cli-drive", "drive", *common, "--v", "0.3", "--omega", "0.2", "--duration", "3"
        ),
        log=log,
    )


@pytest.fixture
def make_driver(vcan_channel: str, profile: Profile) -> Iterator[Callable[[], JoyUnitDriver]]:
    """Factory for a driver in this process on its own SocketCAN socket; closed at teardown."""
    drivers: list[JoyUnitDriver] = []

    def make() -> JoyUnitDriver:
        bus = open_bus(interface="socketcan", channel=vcan_channel)
        driver = build_driver(bus=bus, profile=profile, clock=MonotonicClock(), rate_hz=50.0)
        drivers.append(driver)
        return driver

    yield make
    for driver in drivers:
        driver.close()


# --------------------------------------------------------------------------- tests


@pytest.mark.usefixtures("sim_process")  # its imports overlap the CLI processes' run
def test_cli_sim_record_monitor_drive_on_vcan0(
    *,
    cli_peers: CliPeers,
    profile: Profile,
    hil_timing: HilTiming,
    record_property: Callable[[str, object], None],
) -> None:
    peers = cli_peers
    for peer in (peers.sim, peers.record, peers.monitor, peers.drive):
        peer.expect(r"^LOADED$", seconds=15)
    # sim_process only imports meanwhile: the CLI simulator is the drive here.
    peers.sim.send_line("GO")
    hil_timing.wait_until(lambda: "simulating" in peers.sim.stderr, 10, "the CLI simulator")
    for peer in (peers.record, peers.monitor):
        peer.send_line("GO")
    hil_timing.wait_until(
        lambda: has_can_socket(peers.record.proc.pid) and has_can_socket(peers.monitor.proc.pid),
        10,
        "record and monitor to open the bus",
    )
    peers.drive.send_line("GO")
    assert peers.drive.wait(seconds=15) == 0, peers.drive.stderr
    for peer in (peers.sim, peers.record, peers.monitor):
        peer.proc.send_signal(signal.SIGTERM)
        assert peer.wait(seconds=10) == 0, peer.stderr

    drive_out = flat(peers.drive.stderr)
    match = re.search(
        rf"stopped \((.*?)\); odometry {POSE} rad; sent (\d+), feedback (\d+), "
        r"malformed (\d+), send errors (\d+)",
        drive_out,
    )
    assert match, drive_out
    reason = match.group(1)
    odom = Pose2D(*(float(v) for v in match.groups()[1:4]))
    sent, feedback, malformed, send_errors = (int(v) for v in match.groups()[4:])
    assert reason == "duration elapsed", drive_out
    assert feedback > 0 and malformed == 0 and send_errors == 0

    sim_out = flat(peers.sim.stderr)
    match = re.search(rf"simulator stopped: commands (\d+), .*ground truth {POSE}", sim_out)
    assert match, sim_out
    commands = int(match.group(1))
    truth = Pose2D(*(float(v) for v in match.groups()[1:4]))
    record_property("cli_drive_odometry", str(odom))
    record_property("cli_sim_ground_truth", str(truth))
    assert sent - 5 <= commands <= sent

    # record: a candump log holding the feedback before the drive and every command sent.
    assert "recorded to" in peers.record.stderr
    frames = list(can.CanutilsLogReader(peers.log))
    command_id = profile.command.message.frame_id
    ids = [msg.arbitration_id for msg in frames]
    assert ids.count(command_id) == sent
    assert profile.feedback.message.frame_id in ids[: ids.index(command_id)]

    # monitor: the same odometry from the same frames, the unit's status and battery.
    table = "\n".join(peers.monitor.lines)
    match = re.search(rf"odometry \(m, rad\)\W+{POSE}", table)
    assert match, table
    seen = Pose2D(*(float(v) for v in match.groups()))
    record_property("cli_monitor_odometry", str(seen))
    feedback_row = re.search(r"│ feedback\s+│ (\d+)", table)
    assert feedback_row and int(feedback_row.group(1)) >= feedback, table
    assert re.search(r"battery \(V\)\W+25\.20", table), table

    # Odometry: drive's (kernel stamps mapped to its clock) and monitor's (kernel stamps as they
    # are) against the CLI simulator's ground truth.
    rejects = re.search(r"odometry rejects\W+(\d+)", table)
    diagnostics = f"monitor odometry {seen}, monitor odometry rejects {rejects and rejects[1]}"
    check_odometry(seen, truth, hil_timing, diagnostics, min_distance_m=0.4)
    check_odometry(odom, truth, hil_timing, diagnostics, min_distance_m=0.4)


def run_profile(
    driver: JoyUnitDriver, phases: list[tuple[float, float, float]]
) -> tuple[list[TickResult], list[int]]:
    """Tick ``driver`` thread-less at its rate through ``phases`` (duration s, v, omega), then
    shut down until disabled; returns every tick's result and the index ending each phase."""
    results: list[TickResult] = []
    ends: list[int] = []
    pause = threading.Event()
    period_s = driver.period_ns / NS_PER_S
    for duration_s, v_m_s, omega_rad_s in phases:
        end_ns = driver.clock.now_ns() + round(duration_s * NS_PER_S)
        while driver.clock.now_ns() < end_ns:
            driver.set_velocity(v_m_s, omega_rad_s)
            results.append(driver.tick())
            pause.wait(period_s)
        ends.append(len(results))
    driver.begin_shutdown("profile done")
    for _ in range(1000):
        results.append(driver.tick())
        if driver.disabled:
            break
        pause.wait(period_s)
    assert driver.disabled, "the driver never finished its shutdown ramp"
    return results, ends


def test_driver_follows_a_profile_odometry_tracks_ground_truth_candump_decodes(
    *,
    sim: SimPeer,
    make_driver: Callable[[], JoyUnitDriver],
    profile: Profile,
    vcan_channel: str,
    can_utils: CanUtils,
    spawn_peer: SpawnPeer,
    hil_timing: HilTiming,
    record_property: Callable[[str, object], None],
) -> None:
    command_id = profile.command.message.frame_id
    argv = [can_utils.candump, "-L", f"{vcan_channel},{command_id:03X}:7FF,{MARKER_ID:03X}:7FF"]
    stdbuf = shutil.which("stdbuf")
    dump = spawn_peer([stdbuf, "-oL", *argv] if stdbuf else argv, name="candump")
    marker_bus = open_bus(interface="socketcan", channel=vcan_channel)
    try:
        marker = can.Message(arbitration_id=MARKER_ID, data=b"\x01", is_extended_id=False)
        line = r"^\(\d+\.\d+\) \S+ 7A0#01$"

        def marked() -> bool:  # candump has no ready signal: mark until it shows a marker
            marker_bus.send(marker)
            return any(re.search(line, text) for text in dump.drain())

        hil_timing.wait_until(marked, 10, "candump to show a marker frame", poll_s=0.1)

        gt0, commands0 = sim.settled(hil_timing)
        driver = make_driver()
        # At rest first: the first ticks of a fresh driver are slow in the VM.
        phases = [(1.0, 0.0, 0.0), (1.5, 0.3, 0.0), (1.5, 0.3, 0.4), (1.5, 0.0, 0.0)]
        results, ends = run_profile(driver, phases)
        gt1, commands1 = sim.settled(hil_timing)
        driver.poll()

        marker_bus.send(can.Message(arbitration_id=MARKER_ID, data=b"\x02", is_extended_id=False))
        dump.expect(r"^\(\d+\.\d+\) \S+ 7A0#02$", seconds=10)  # FIFO: every command is in
    finally:
        marker_bus.shutdown()

    # Followed: no fault, each phase's target reached, acceleration within the profile's limits.
    assert driver.fault is None, driver.fault
    assert driver.counters.send_errors == 0
    limits = profile.limits
    for end, (_, v_m_s, omega_rad_s) in zip(ends, phases, strict=True):
        last = results[end - 1]
        assert last.enable
        assert last.v_m_s == pytest.approx(v_m_s, abs=0.01), (end, last)
        assert last.omega_rad_s == pytest.approx(omega_rad_s, abs=0.02), (end, last)
    for prev, cur in itertools.pairwise(results[: ends[-1]]):
        dt_s = (cur.stamp_ns - prev.stamp_ns) / NS_PER_S
        assert abs(cur.v_m_s - prev.v_m_s) <= limits.max_linear_accel_m_s2 * dt_s * 1.05 + 1e-9
        assert (
            abs(cur.omega_rad_s - prev.omega_rad_s)
            <= limits.max_angular_accel_rad_s2 * dt_s * 1.05 + 1e-9
        )
    assert not results[-1].enable and results[-1].v_m_s == 0.0

    # candump's view of the bus, decoded with the project's DBC, is what the driver meant.
    dump.stop()
    frames = [
        bytes.fromhex(m.group(1))
        for text in dump.lines
        if (m := re.search(rf"^\(\d+\.\d+\) \S+ {command_id:03X}#([0-9A-F]+)$", text))
    ]
    meant = [r for r in results if r.enable] + [results[-1]] * DISABLE_FRAMES
    assert len(frames) == driver.counters.sent == len(meant)
    message = profile.database.get_message_by_frame_id(command_id)
    counters = []
    for data, result in zip(frames, meant, strict=True):
        decoded = message.decode(data, decode_choices=False)
        left, right = wheel_commands(profile, result)
        assert decoded["LeftWheelSpeed"] == pytest.approx(left, abs=0.0011)
        assert decoded["RightWheelSpeed"] == pytest.approx(right, abs=0.0011)
        assert decoded["HostControl"] == int(result.enable)
        assert decoded["Checksum"] == sum(data[:7]) & 0xFF  # sum8 over the other bytes
        counters.append(decoded["AliveCounter"])
    assert all((b - a) % 16 == 1 for a, b in itertools.pairwise(counters))
    # The simulator process took them (alive counter advancing); the last few may still wait
    # in its socket when its pose has settled.
    assert len(frames) - DISABLE_FRAMES <= commands1 - commands0 <= len(frames)

    # Odometry (driver's process) against the simulator's ground truth (its process).
    gaps = driver.odometry.counters.rejected_gaps
    assert gaps == 0, (
        f"{gaps} feedback gaps of 0.9 s or more (16-bit counters cannot be unwrapped over them): "
        "the machine starved the simulator process"
    )
    moved = gt0.inverse() @ gt1
    odom = driver.odometry.pose
    record_property("profile_ground_truth_moved", str(moved))
    record_property("profile_odometry", str(odom))
    diagnostics = (
        f"odometry {driver.odometry.counters}, stamp mapper resyncs {driver.stamps.resyncs}"
    )
    record_property("profile_diagnostics", diagnostics)
    assert moved.yaw > (0.01 if hil_timing.in_vm else 0.3)
    check_odometry(odom, moved, hil_timing, diagnostics, min_distance_m=0.5)


def test_cansend_feedback_moves_odometry_and_a_fault_status_latches(
    *,
    sim: SimPeer,
    make_driver: Callable[[], JoyUnitDriver],
    profile: Profile,
    vcan_channel: str,
    can_utils: CanUtils,
    hil_timing: HilTiming,
) -> None:
    database = profile.database
    encoders = database.get_message_by_name(profile.feedback.message.name)
    status = database.get_message_by_name(profile.status.message.name)
    sim.silent(True)  # only cansend speaks for the drive now
    try:
        driver = make_driver()  # thread-less: poll() takes what the kernel queued
        driver.poll()
        received = driver.counters.feedback

        def frame(left: int, right: int) -> str:
            data = encoders.encode({"LeftCount": left, "RightCount": right})
            return f"{encoders.frame_id:03X}#{data.hex().upper()}"

        # Both wheels 400 counts forward, then the right wheel alone 400 more. One shell runs
        # the four cansends 0.1 s apart: 16-bit counters 0.9 s apart cannot be unwrapped (the
        # odometry takes such a frame as a new baseline; from Python each cansend costs about
        # that much in the VM), and frames handled in one burst by a fresh driver all map to
        # the same instant (its StampMapper has not learnt the latency yet), so their motion
        # would be rejected as impossibly fast.
        counts = [(1000, 1000), (1200, 1200), (1400, 1400), (1400, 1800)]
        script = "; sleep 0.1; ".join(
            f"{can_utils.cansend} {vcan_channel} {frame(*c)}" for c in counts
        )
        injector = subprocess.Popen(["sh", "-ec", script])
        try:  # poll while they come, one by one
            hil_timing.wait_until(
                lambda: driver.poll() >= 0 and driver.counters.feedback == received + 4,
                10,
                "the four cansend feedback frames",
            )
        finally:
            assert injector.wait(timeout=hil_timing.timeout(10)) == 0
        odom = driver.odometry.pose
        odometry_counters = dataclasses.replace(driver.odometry.counters)
        assert driver.fault is None

        # A fault status from cansend latches; the unit's later "all well" does not clear it.
        fault = {"State": 3, "EStop": 0, "FaultCode": 0x10, "BatteryVoltage": 24.0}
        cansend(can_utils, vcan_channel, status.frame_id, status.encode(fault), hil_timing)
        hil_timing.wait_until(
            lambda: driver.poll() >= 0 and driver.fault is not None, 10, "the fault to latch"
        )
        assert "drive reports" in str(driver.fault) and "0x0010" in str(driver.fault)
        well = {"State": 2, "EStop": 0, "FaultCode": 0, "BatteryVoltage": 24.0}
        cansend(can_utils, vcan_channel, status.frame_id, status.encode(well), hil_timing)
        hil_timing.wait_until(
            lambda: driver.poll() >= 0 and driver.status is not None and not driver.status.faulted,
            10,
            "the healthy status",
        )
        driver.set_velocity(0.3, 0.0)
        held = driver.tick()
        assert driver.fault is not None and held.v_m_s == 0.0
        assert driver.battery_voltage_v == pytest.approx(24.0)

        # Reset needs fresh feedback; then motion resumes with a new setpoint.
        data = encoders.encode({"LeftCount": 1400, "RightCount": 1800})
        cansend(can_utils, vcan_channel, encoders.frame_id, data, hil_timing)
        hil_timing.wait_until(
            lambda: driver.poll() >= 0 and driver.counters.feedback == received + 5,
            10,
            "fresh feedback",
        )
        assert driver.reset() is None
        driver.set_velocity(0.3, 0.0)
        moving = driver.tick()
        assert driver.fault is None and moving.enable and moving.v_m_s > 0.0
    finally:
        sim.silent(False)

    # Last, the odometry of the four injected frames (see check_odometry for the VM).
    geometry = profile.geometry
    step_m = 400 / geometry.counts_per_wheel_rev * math.tau * geometry.wheel_radius_m
    turn_rad = step_m / geometry.track_m  # pivot about the left wheel
    half = geometry.track_m / 2
    expected = Pose2D(step_m, 0.0, 0.0) @ Pose2D(
        half * math.sin(turn_rad), half * (1 - math.cos(turn_rad)), turn_rad
    )
    if odometry_counters.rejected_gaps and hil_timing.in_vm:
        pytest.xfail(f"VM: cansend processes started 0.9 s or more apart: {odometry_counters}")
    assert odometry_counters.rejected_gaps == 0, "cansend frames 0.9 s or more apart"
    assert odometry_counters.rejected_jumps == 0, "cansend frames handled in one burst"
    assert odom.distance_to(expected) < 1e-6, (odom, expected)
    assert odom.yaw == pytest.approx(expected.yaw, abs=1e-6)


def test_cangen_flood_neither_stalls_the_control_loop_nor_reaches_python(
    *,
    sim: SimPeer,
    make_driver: Callable[[], JoyUnitDriver],
    profile: Profile,
    vcan_channel: str,
    can_utils: CanUtils,
    spawn_peer: SpawnPeer,
    hil_timing: HilTiming,
    record_property: Callable[[str, object], None],
) -> None:
    driver = make_driver()
    bus = driver.bus
    # Count what python-can reads from the kernel socket (before its own software filtering).
    seen: collections.Counter[int] = collections.Counter()
    recv_internal = bus._recv_internal

    def counting_recv(timeout: float | None) -> tuple[can.Message | None, bool]:
        msg, filtered = recv_internal(timeout)
        if msg is not None:
            seen[msg.arbitration_id] += 1
        return msg, filtered

    bus._recv_internal = counting_recv  # type: ignore[method-assign]
    assert kernel_filter_ids(bus.socket) == set(profile.host_rx_ids)
    window_s = 3.0
    pause = threading.Event()

    def ticks_between(start_ns: int, end_ns: int) -> int:
        return sum(start_ns <= t < end_ns for t in list(driver.tick_stamps_ns))

    with setpoints(driver, 0.0, 0.0):
        driver.start()
        hil_timing.wait_until(lambda: driver.counters.feedback > 10, 10, "feedback")
        t0 = driver.clock.now_ns()
        pause.wait(window_s)
        t1 = driver.clock.now_ns()
        tx0, sent0 = interface_tx_packets(vcan_channel), driver.counters.sent
        flood = spawn_peer(
            [
                can_utils.cangen,
                vcan_channel,
                "-g",
                "0",
                "-I",
                f"{FLOOD_ID:03X}",
                "-L",
                "8",
                "-D",
                "i",
                "-p",
                "10",
            ],
            name="cangen",
        )
        hil_timing.wait_until(
            lambda: interface_tx_packets(vcan_channel) - tx0 > 1000, 10, "the flood to start"
        )
        t2 = driver.clock.now_ns()
        pause.wait(window_s)
        t3 = driver.clock.now_ns()
        assert flood.proc.poll() is None, f"cangen ended\n{flood.stderr}"
        flood.stop()
        tx1, sent1 = interface_tx_packets(vcan_channel), driver.counters.sent

    base_hz = ticks_between(t0, t1) / ((t1 - t0) / NS_PER_S)
    flood_hz = ticks_between(t2, t3) / ((t3 - t2) / NS_PER_S)
    flood_frames = (tx1 - tx0) - (sent1 - sent0)
    record_property("flood_loop_hz", f"{base_hz:.1f} before, {flood_hz:.1f} during")
    record_property("flood_frames_per_s", round(flood_frames / ((t3 - t2) / NS_PER_S)))
    record_property("flood_socket_reads_by_id", str(dict(seen)))
    record_property("flood_fault", str(driver.fault))
    assert flood_frames > 20 * (sent1 - sent0), "the flood was not much of a flood"
    assert driver._thread is not None and driver._thread.is_alive()
    assert driver.counters.handler_errors == 0
    # Still cycling at roughly its rate: not stalled by the flood.
    assert flood_hz > 0.5 * base_hz, (base_hz, flood_hz)
    # Kernel filters: not one flood frame reached Python.
    assert FLOOD_ID not in seen
    assert set(seen) <= set(profile.host_rx_ids), seen
    assert driver.counters.unknown_ids == 0


def test_link_down_latches_and_up_recovers_only_after_reset(
    sim: SimPeer,
    make_driver: Callable[[], JoyUnitDriver],
    vcan_link: VcanLink,
    hil_timing: HilTiming,
    record_property: Callable[[str, object], None],
) -> None:
    driver = make_driver()
    with setpoints(driver, 0.2, 0.0):
        driver.start()
        hil_timing.wait_until(
            lambda: driver.last_tick is not None and driver.last_tick.v_m_s > 0.1,
            10,
            "the driver to move",
        )
        assert driver.fault is None

        vcan_link.down()
        hil_timing.wait_until(
            lambda: driver.fault is not None and driver.counters.send_errors > 0,
            10,
            "failed sends to latch a fault",
        )
        record_property("link_down_fault", str(driver.fault))
        assert "Network is down" in str(driver.fault)
        hil_timing.wait_until(
            lambda: driver.last_tick is not None and driver.last_tick.v_m_s == 0.0,
            10,
            "the commanded speed to reach zero",
        )

        vcan_link.up()
        sent = driver.counters.sent
        hil_timing.wait_until(lambda: driver.counters.sent > sent + 10, 10, "sends to succeed")
        # Up again, the setpoint still asks for 0.2 m/s, but the latch holds the chair.
        assert driver.fault is not None
        assert driver.last_tick is not None and driver.last_tick.v_m_s == 0.0

        hil_timing.wait_until(lambda: driver.reset() is None, 10, "a reset to be accepted")
        hil_timing.wait_until(
            lambda: (
                (driver.last_tick is not None and driver.last_tick.v_m_s > 0.1)
                or "receive thread stopped" in str(driver.fault)
            ),
            10,
            "motion after the reset",
        )
        assert driver.fault is None, f"latched again after the reset: {driver.fault}"
