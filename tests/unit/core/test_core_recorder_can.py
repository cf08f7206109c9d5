"""Raw CAN frames into recordings: the Joy Unit driver's frame listeners (both directions, stack
and original stamps) and the recorders' ``can_frame`` with the original stamp."""

from __future__ import annotations

import json
from pathlib import Path

import can
from mcap.reader import make_reader

from robotstack.cli.joyunit import build_driver
from robotstack.clock import ManualClock
from robotstack.drivers.joyunit import JoyUnitSimulator, load_profile
from robotstack.drivers.joyunit.virtual import virtual_bus_pair
from robotstack.runtime.recorder import McapRecorder, NullRecorder, can_frame_listener
from robotstack.runtime.recorders import FanOutRecorder

START_NS = 5_000_000_000
#: The simulator stamps its frames on a clock this far (ns) from the host's, like a kernel
#: wall-clock stamp against a monotonic stack clock.
DOMAIN_OFFSET_NS = 1_700_000_000_000_000_000


def _frames(path: Path) -> list[dict[str, object]]:
    with path.open("rb") as handle:
        return [
            json.loads(message.data)
            for _, channel, message in make_reader(handle).iter_messages(topics=["/can/frames"])
        ]


def test_driver_reports_every_frame_with_both_stamps() -> None:
    profile = load_profile("joyunit-x")
    host_clock = ManualClock(START_NS)
    unit_clock = ManualClock(START_NS + DOMAIN_OFFSET_NS)
    host_bus, unit_bus = virtual_bus_pair()
    sim = JoyUnitSimulator(bus=unit_bus, profile=profile, clock=unit_clock)
    seen: list[tuple[can.Message, int, int | None]] = []
    driver = build_driver(bus=host_bus, profile=profile, clock=host_clock)
    driver.add_frame_listener(lambda msg, stamp, original: seen.append((msg, stamp, original)))
    try:
        for _ in range(50):
            driver.set_velocity(0.3, 0.0)
            now = host_clock.advance(driver.period_ns)
            unit_clock.advance(driver.period_ns)
            sim.step()
            driver.tick(now)
    finally:
        driver.close()
        unit_bus.shutdown()
    sent = [(m, s, o) for m, s, o in seen if not m.is_rx]
    received = [(m, s, o) for m, s, o in seen if m.is_rx]
    assert len(sent) == driver.counters.sent  # 50 commands + the disable frames
    assert len(received) == driver.counters.received > 0
    assert all(o is None for _, _, o in sent)
    assert {m.arbitration_id for m, _, _ in sent} == {profile.command.message.frame_id}
    assert {m.arbitration_id for m, _, _ in received} <= set(profile.host_rx_ids)
    for _, stamp, original in received:
        assert original is not None
        assert abs(original - DOMAIN_OFFSET_NS - stamp) <= driver.period_ns  # on the host clock
        assert START_NS <= stamp <= host_clock.now_ns()
    stamps = [s for _, s, _ in received]
    assert stamps == sorted(stamps)


def test_a_failing_listener_is_counted_and_does_not_stop_the_drive() -> None:
    profile = load_profile("joyunit-x")
    clock = ManualClock(START_NS)
    host_bus, unit_bus = virtual_bus_pair()
    sim = JoyUnitSimulator(bus=unit_bus, profile=profile, start_ns=START_NS)

    def broken(msg: can.Message, stamp: int, original: int | None) -> None:
        raise RuntimeError("disk full")

    driver = build_driver(bus=host_bus, profile=profile, clock=clock)
    driver.add_frame_listener(broken)
    try:
        for _ in range(25):
            driver.set_velocity(0.3, 0.0)
            now = clock.advance(driver.period_ns)
            sim.step(now)
            driver.tick(now)
        assert driver.fault is None
        assert driver.counters.listener_errors == driver.counters.sent + driver.counters.received
        assert sim.ground_truth.x > 0.0
    finally:
        driver.close()
        unit_bus.shutdown()


def test_mcap_can_frames_keep_original_stamp_and_direction(tmp_path: Path) -> None:
    path = tmp_path / "can.mcap"
    clock = ManualClock(10_000)
    mcap = McapRecorder(path, clock=clock, wall_clock=ManualClock(10_000))
    recorder = FanOutRecorder([mcap, NullRecorder()])
    record = can_frame_listener(recorder, clock)
    rx = can.Message(arbitration_id=0x181, data=b"\x01\x02", is_extended_id=False, is_rx=True)
    tx = can.Message(arbitration_id=0x201, data=b"\xff" * 8, is_extended_id=False, is_rx=False)
    clock.advance(5_000)
    record(rx, 1_000, 1_700_000_000_000_000_123)  # stamped by the kernel before it was seen
    clock.advance(1_000)
    record(tx, 2_000, None)
    recorder.close()
    with path.open("rb") as handle:
        log_times = [
            m.log_time for _, _, m in make_reader(handle).iter_messages(topics=["/can/frames"])
        ]
    assert log_times == [15_000, 16_000]  # when the listener saw each frame
    frames = _frames(path)
    assert frames == [
        {
            "stamp_ns": 1_000,
            "id": 0x181,
            "dlc": 2,
            "data": "0102",
            "extended": False,
            "error_frame": False,
            "original_stamp_ns": 1_700_000_000_000_000_123,
            "direction": "rx",
        },
        {
            "stamp_ns": 2_000,
            "id": 0x201,
            "dlc": 8,
            "data": "ff" * 8,
            "extended": False,
            "error_frame": False,
            "original_stamp_ns": None,
            "direction": "tx",
        },
    ]
    assert mcap.counts["/can/frames"] == 2
