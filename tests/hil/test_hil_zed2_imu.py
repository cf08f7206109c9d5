"""The ZED2 sensor driver against a virtual sensor MCU on the kernel's uhid.

``hil_zed2_uhid.py`` (a separate process) creates a HID device with the camera's USB ids through
``/dev/uhid``; the kernel's hid-generic gives it a ``/dev/hidrawN``. The driver under test finds
it through sysfs (``scan_sensors``), enables the stream and pings it through real
``HIDIOCSFEATURE``/``HIDIOCGFEATURE`` ioctls, and reads its 400 Hz reports from the hidraw node.
Faults: malformed reports, a timestamp jump back, a stalled stream, the device removed
mid-stream. Skipped where ``/dev/uhid`` is absent; run them with ``tools/hil-run``.
"""

from __future__ import annotations

import sys
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any, TypeAlias

import pytest

from robotstack.clock import MonotonicClock
from robotstack.drivers.zed2.hid_discovery import scan_sensors
from robotstack.drivers.zed2.hidraw import SensorError
from robotstack.drivers.zed2.imu_stream import ImuStream, LiveImu, open_live, ping

# Fixture types live in tests/hil/conftest.py, which is not importable as a module.
HilTiming: TypeAlias = Any
Peer: TypeAlias = Any

pytestmark = pytest.mark.hil

PEER = Path(__file__).resolve().parent / "hil_zed2_uhid.py"


def _start(spawn: Any, hil_timing: HilTiming) -> tuple[Peer, str, str]:
    uniq = f"hil{uuid.uuid4().hex[:8]}"
    peer = spawn([sys.executable, str(PEER), uniq], name="zed2-uhid", stdin=True)
    node = peer.expect(r"^READY (/dev/hidraw\d+)$", seconds=60).group(1)
    return peer, uniq, node


@pytest.fixture(scope="module")
def mcu(
    uhid_path: Path, module_spawn_peer: Any, hil_timing: HilTiming
) -> Iterator[tuple[Peer, str, str]]:
    """One virtual MCU for the module's stream tests: (peer, uniq, hidraw node)."""
    yield _start(module_spawn_peer, hil_timing)


def _poll_until(live: LiveImu, hil_timing: HilTiming, samples: int, seconds: float) -> int:
    got = 0

    def enough() -> bool:
        nonlocal got
        live.device.wait(0.05)
        got += len(live.stream.poll().samples)
        return got >= samples

    hil_timing.wait_until(enough, seconds, f"{samples} IMU samples")
    return got


def test_discovery_finds_the_virtual_sensor(mcu: tuple[Peer, str, str]) -> None:
    _, uniq, node = mcu
    found = {d.path: d for d in scan_sensors().found}
    assert node in found, f"{node} not among {sorted(found)}"
    device = found[node]
    assert device.model == "ZED2" and device.serial == uniq


def test_stream_enable_ping_and_400_hz_reports(
    mcu: tuple[Peer, str, str], hil_timing: HilTiming
) -> None:
    peer, _, node = mcu
    clock = MonotonicClock()
    live = open_live(clock, node)
    try:
        start = clock.now_ns()
        got = _poll_until(live, hil_timing, 800, 30)
        elapsed_s = (clock.now_ns() - start) / 1e9
        peer.send_line("STATS")
        streaming, pings, sent = (
            int(v) for v in peer.expect(r"^STATS (\d) (\d+) (\d+)$", seconds=10).groups()
        )
    finally:
        live.close()
    assert streaming == 1 and pings >= 1
    counters = live.stream.parser.counters
    assert counters.rejected == 0 and counters.accepted == got
    assert got <= sent
    if not hil_timing.in_vm:  # under emulation the peer cannot keep 400 Hz
        assert got / elapsed_s == pytest.approx(400, rel=0.2)
    peer.send_line("STATS")
    assert peer.expect(r"^STATS (\d)", seconds=10).group(1) == "0"  # close() turned it off


def test_malformed_reports_and_a_timestamp_jump_are_counted(
    mcu: tuple[Peer, str, str], hil_timing: HilTiming
) -> None:
    peer, _, node = mcu
    clock = MonotonicClock()
    live = open_live(clock, node)
    raw: list[bytes] = []

    def recording(max_reports: int) -> list[bytes]:
        reports = live.device.read_reports(max_reports)
        raw.extend(reports)  # what the kernel hands over
        return reports

    live.stream = ImuStream(
        clock, recording, new_env_scales=True, keep_alive=lambda: ping(live.device)
    )
    counters = live.stream.parser.counters

    def poll_until(condition: Any, what: str) -> None:
        def done() -> bool:
            live.device.wait(0.05)
            live.stream.poll()
            return bool(condition())

        hil_timing.wait_until(done, 30, what)

    try:
        poll_until(lambda: counters.accepted >= 40, "40 samples")
        peer.send_line("MALFORMED 6")
        peer.expect("^OK$", seconds=10)
        poll_until(lambda: counters.imu_not_valid >= 2, "the two reports flagged not valid")
        peer.send_line("JUMP")
        peer.expect("^OK$", seconds=10)
        poll_until(lambda: counters.rebaselines >= 1, "the timestamp jump taken as a restart")
        accepted = counters.accepted
        poll_until(lambda: counters.accepted >= accepted + 40, "40 samples after the jump")
    finally:
        live.close()
    # The kernel drops input reports shorter than declared or with an undeclared report ID
    # before hidraw (6.1); whatever reaches the driver is counted, none is parsed.
    assert counters.too_short == sum(len(r) < 62 for r in raw)
    assert counters.wrong_id == sum(len(r) >= 62 and r[0] != 1 for r in raw)
    assert counters.imu_not_valid == 2
    assert counters.out_of_order == 2 and counters.rebaselines == 1


def test_stalled_stream_turns_stale(mcu: tuple[Peer, str, str], hil_timing: HilTiming) -> None:
    peer, _, node = mcu
    live = open_live(MonotonicClock(), node)
    try:
        _poll_until(live, hil_timing, 40, 30)
        assert not live.stream.stale
        peer.send_line("STALL 1")
        peer.expect("^OK$", seconds=10)

        def stale() -> bool:
            live.device.wait(0.05)
            live.stream.poll()
            return live.stream.stale

        hil_timing.wait_until(stale, 10, "the stream to turn stale")
        peer.send_line("STALL 0")
        peer.expect("^OK$", seconds=10)
        _poll_until(live, hil_timing, 40, 30)
        assert not live.stream.stale
    finally:
        live.close()


def test_device_removed_mid_stream_is_an_error(
    uhid_path: Path, spawn_peer: Any, hil_timing: HilTiming
) -> None:
    peer, _, node = _start(spawn_peer, hil_timing)
    live = open_live(MonotonicClock(), node)
    try:
        _poll_until(live, hil_timing, 40, 30)
        peer.send_line("DESTROY")
        peer.expect("^OK$", seconds=10)

        def read_fails() -> bool:
            live.device.wait(0.05)
            try:
                live.stream.poll()
            except SensorError as exc:
                errors.append(exc)
                return True
            return False

        errors: list[SensorError] = []
        hil_timing.wait_until(read_fails, 10, "a read error after the device went away")
        assert node in str(errors[0]) and "read failed" in str(errors[0])
    finally:
        live.close()
