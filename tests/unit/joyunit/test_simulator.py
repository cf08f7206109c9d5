"""The simulator peer on a virtual bus, stepped by a manual clock."""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import can
import pytest

from robotstack.drivers.joyunit import (
    DriveStatus,
    JoyUnitSimulator,
    MalformedFrameError,
    ProfileCodec,
    WheelFeedback,
)
from robotstack.drivers.joyunit.profile import Profile
from robotstack.drivers.joyunit.virtual import virtual_bus_pair

MS = 1_000_000


class Peer:
    """A simulator and a raw host bus (no driver): the test plays the host."""

    def __init__(self, profile: Profile, **kwargs: object) -> None:
        self.profile = profile
        self.codec = ProfileCodec(profile)
        self.host, unit = virtual_bus_pair()
        self.sim = JoyUnitSimulator(bus=unit, profile=profile, **kwargs)  # type: ignore[arg-type]
        self.now = 0
        self.counter = 0

    def command(self, v: float, omega: float = 0.0, *, enable: bool = True) -> None:
        self.counter += 1
        self.host.send(self.codec.encode_command(v, omega, enable=enable, counter=self.counter))

    def run(self, seconds: float, v: float | None = None, omega: float = 0.0) -> list[can.Message]:
        frames: list[can.Message] = []
        for _ in range(round(seconds / 0.02)):
            if v is not None:
                self.command(v, omega)
            self.now += 20 * MS
            self.sim.step(self.now)
            while (msg := self.host.recv(0)) is not None:
                frames.append(msg)
        return frames

    def decoded(self, frames: list[can.Message]) -> list[object]:
        out: list[object] = []
        for msg in frames:
            try:
                out.append(self.codec.decode(msg, round(msg.timestamp * 1e9), None))
            except MalformedFrameError as exc:
                out.append(exc)
        return out


@pytest.fixture
def peer(profile: Profile) -> Iterator[Peer]:
    p = Peer(profile)
    yield p
    p.host.shutdown()
    p.sim.bus.shutdown()


def test_publishes_at_cycle_times(peer: Peer) -> None:
    frames = peer.run(1.0)
    feedback = [m for m in frames if m.arbitration_id == peer.profile.feedback.message.frame_id]
    status = [m for m in frames if m.arbitration_id == peer.profile.status.message.frame_id]
    assert len(feedback) == round(1.0 / peer.profile.feedback.cycle_time_s) + 1
    assert len(status) == round(1.0 / peer.profile.status.cycle_time_s) + 1
    stamps = [m.timestamp for m in feedback]
    gaps = {round(b - a, 6) for a, b in itertools.pairwise(stamps)}
    assert gaps == {peer.profile.feedback.cycle_time_s}


def test_drives_straight_and_reports_host_control(peer: Peer) -> None:
    frames = peer.run(4.0, v=0.5)
    assert peer.sim.host_control
    assert peer.sim.wheel_speeds_m_s == pytest.approx((0.5, 0.5), abs=1e-3)
    gt = peer.sim.ground_truth
    assert 1.6 < gt.x < 2.0 and abs(gt.y) < 1e-9 and gt.yaw == 0.0
    statuses = [d for d in peer.decoded(frames) if isinstance(d, DriveStatus)]
    assert statuses[-1].host_control


def test_turns_in_place(peer: Peer) -> None:
    peer.run(2.0, v=0.0, omega=0.5)
    gt = peer.sim.ground_truth
    assert abs(gt.x) < 1e-9 and abs(gt.y) < 1e-9 and 0.6 < gt.yaw < 1.0


def test_own_command_timeout_stops_within_timeout_plus_one_cycle(peer: Peer) -> None:
    peer.run(2.0, v=0.6)
    assert peer.sim.host_control
    peer.run(0.25)  # its command timeout
    peer.run(0.02)
    assert not peer.sim.host_control
    assert peer.sim.counters.command_timeouts == 1
    speed = peer.sim.wheel_speeds_m_s[0]
    assert speed < 0.6
    peer.run(2.0)
    assert peer.sim.wheel_speeds_m_s == pytest.approx((0.0, 0.0), abs=1e-4)


def test_disable_frame_stops(peer: Peer) -> None:
    peer.run(1.0, v=0.6)
    for _ in range(5):
        peer.command(0.6, enable=False)
        peer.run(0.02)
    assert not peer.sim.host_control
    peer.run(2.0)
    assert peer.sim.wheel_speeds_m_s == pytest.approx((0.0, 0.0), abs=1e-4)


def test_stale_alive_counter_is_ignored(peer: Peer) -> None:
    if peer.profile.command.alive_counter is None:
        pytest.skip("profile has no alive counter")
    msg = peer.codec.encode_command(0.5, 0.0, enable=True, counter=3)
    for _ in range(10):
        peer.host.send(msg)
    peer.run(0.5)
    assert peer.sim.counters.commands == 1
    assert peer.sim.counters.stale_counters == 9


def test_malformed_commands_are_counted(peer: Peer) -> None:
    msg = peer.codec.encode_command(0.5, 0.0, enable=True, counter=1)
    peer.host.send(
        can.Message(arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id, data=b"1")
    )
    peer.run(0.1)
    assert peer.sim.counters.malformed_commands == 1
    assert not peer.sim.host_control


def test_fault_injection_reports_fault_and_refuses_motion(peer: Peer) -> None:
    peer.sim.inject(fault_code=0x8)
    frames = peer.run(1.0, v=0.5)
    statuses = [d for d in peer.decoded(frames) if isinstance(d, DriveStatus)]
    assert statuses and all(s.faulted and s.fault_code == 0x8 for s in statuses)
    assert peer.sim.ground_truth.x == 0.0
    peer.sim.inject(fault_code=0, estop=True)
    statuses = [d for d in peer.decoded(peer.run(0.3, v=0.5)) if isinstance(d, DriveStatus)]
    assert all(s.estop for s in statuses)
    peer.sim.clear_faults()
    peer.run(1.0, v=0.5)
    assert peer.sim.ground_truth.x > 0.0


def test_silent(peer: Peer) -> None:
    peer.sim.inject(silent=True)
    assert peer.run(0.5) == []
    peer.sim.inject(silent=False)
    assert peer.run(0.5)


def test_drop_fraction(peer: Peer) -> None:
    expected = len(peer.run(2.0))
    sent_before = peer.sim.counters.sent
    peer.sim.inject(drop_fraction=0.5)
    received = len(peer.run(2.0))
    assert 0.3 * expected < received < 0.7 * expected
    assert peer.sim.counters.sent - sent_before == received
    assert abs(peer.sim.counters.dropped + received - expected) <= 3


def test_delay(peer: Peer) -> None:
    peer.sim.inject(delay_s=0.1)
    frames = peer.run(0.08)
    assert frames == []
    frames = peer.run(0.1)
    assert frames
    assert all(m.timestamp <= peer.now / 1e9 - 0.1 + 1e-9 for m in frames)


def test_malformed_frames_cycle_through_kinds(peer: Peer) -> None:
    peer.sim.inject(malformed_fraction=1.0)
    frames = peer.run(0.5)
    decoded = peer.decoded(frames)
    errors = [d for d in decoded if isinstance(d, MalformedFrameError)]
    assert len(errors) == peer.sim.counters.malformed_sent
    texts = " ".join(str(e) for e in errors)
    assert "wrong length" in texts and "unknown frame ID" in texts and "outside" in texts
    assert not any(isinstance(d, WheelFeedback) for d in decoded)


def test_counters_start_near_wraparound(profile: Profile) -> None:
    if profile.feedback.count_modulus is None:
        pytest.skip("wheel-speed profile has no counters")
    modulus = profile.feedback.count_modulus
    peer = Peer(profile, initial_counts=(modulus - 10, modulus - 10))
    decoded = peer.decoded(peer.run(3.0, v=0.8))
    counts = [d.counts for d in decoded if isinstance(d, WheelFeedback) and d.counts]
    assert counts[0] == (modulus - 10, modulus - 10)
    assert any(c[0] < modulus - 10 for c in counts[1:])  # wrapped


def test_time_cannot_run_backwards(peer: Peer) -> None:
    peer.run(0.1)
    with pytest.raises(ValueError, match="backwards"):
        peer.sim.step(0)


def test_step_from_its_own_clock(profile: Profile) -> None:
    from robotstack.clock import ManualClock

    clock = ManualClock(5_000_000_000)
    host, unit = virtual_bus_pair()
    sim = JoyUnitSimulator(bus=unit, profile=profile, clock=clock)
    try:
        clock.advance_s(0.1)
        sim.step()
        assert sim.now_ns == clock.now_ns()
        assert host.recv(0) is not None
    finally:
        host.shutdown()
        unit.shutdown()
    no_clock = JoyUnitSimulator(bus=virtual_bus_pair()[1], profile=profile)
    with pytest.raises(ValueError, match="clock"):
        no_clock.step()


def test_runner_skips_ahead_when_far_behind_its_clock() -> None:
    """A simulator far behind its clock (a stall) skips ahead: one short step, then it follows
    the clock again; nothing integrates over the skipped time."""
    from robotstack.clock import ManualClock
    from robotstack.drivers.joyunit.profile import load_profile
    from robotstack.drivers.joyunit.simulator import MAX_LAG_NS

    profile = load_profile("joyunit-x")
    host, unit = virtual_bus_pair()
    clock = ManualClock(0)
    sim = JoyUnitSimulator(bus=unit, profile=profile, clock=clock)
    sim.step(clock.advance(20_000_000))
    before = sim.ground_truth
    clock.advance(3_600 * 1_000_000_000)  # an hour behind
    sim.skip_to(clock.now_ns() - MAX_LAG_NS)
    sim.step(clock.now_ns())
    assert sim.now_ns == clock.now_ns()
    assert sim.counters.skipped_ns >= 3_599 * 1_000_000_000
    assert sim.ground_truth == before  # no command: the chair stood still anyway
    sim.skip_to(0)  # never backwards
    assert sim.now_ns == clock.now_ns()
    host.shutdown()
    unit.shutdown()
