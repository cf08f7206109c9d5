"""The host driver against the simulator on a virtual bus, stepped by a manual clock."""

from __future__ import annotations

import math
import threading
from typing import TYPE_CHECKING

import can
import pytest

from robotstack.clock import MonotonicClock
from robotstack.drivers.joyunit import ProfileCodec, load_profile
from robotstack.drivers.joyunit import driver as driver_module
from robotstack.drivers.joyunit.profile import Profile
from robotstack.drivers.joyunit.virtual import virtual_bus_pair

if TYPE_CHECKING:
    from conftest import Rig


def test_drives_and_odometry_follows_ground_truth(rig: Rig) -> None:
    rig.run(4.0, v=0.6, omega=0.2)
    assert rig.driver.fault is None
    assert rig.sim.host_control
    gt = rig.sim.ground_truth
    pose = rig.driver.odometry.pose
    assert gt.x > 1.5
    assert pose.distance_to(gt) < 0.01 * rig.sim.distance_m + 0.005
    estimate = rig.driver.estimate
    assert estimate is not None and estimate.ok and estimate.frame == "odom"
    samples = rig.driver.take_feedback()
    assert samples and all(s.stamp_ns <= rig.clock.now_ns() for s in samples)
    assert rig.driver.take_feedback() == []


def test_frame_stamps_are_mapped_and_originals_kept(rig: Rig) -> None:
    rig.run(0.5)
    sample = rig.driver.last_feedback
    assert sample is not None and sample.original_stamp_ns is not None
    # The simulator stamps frames on the same manual clock: the mapping is the identity.
    assert sample.stamp_ns == sample.original_stamp_ns


def test_commanded_velocity_respects_limits(rig: Rig) -> None:
    rig.run(5.0, v=5.0, omega=0.0)
    assert rig.driver.last_tick is not None
    assert rig.driver.last_tick.v_m_s == pytest.approx(rig.profile.limits.max_forward_m_s)


def test_command_timeout_ramps_to_zero_within_timeout_plus_one_cycle(rig: Rig) -> None:
    rig.run(3.0, v=0.8)
    assert rig.driver.last_tick is not None and rig.driver.last_tick.v_m_s == pytest.approx(0.8)
    timeout_ns = round(rig.profile.limits.command_timeout_s * 1e9)
    rig.driver.set_velocity(0.8, 0.0)
    last_setpoint_ns = rig.clock.now_ns()
    first_slower_ns = None
    for _ in range(100):
        rig.cycle()
        assert rig.driver.last_tick is not None
        if rig.driver.last_tick.v_m_s < 0.8 - 1e-9:
            first_slower_ns = rig.driver.last_tick.stamp_ns
            break
    assert first_slower_ns is not None
    age_ns = first_slower_ns - last_setpoint_ns
    assert timeout_ns < age_ns <= timeout_ns + rig.period_ns
    reason = rig.driver.last_tick.reason
    assert reason is not None and "no fresh setpoint" in reason
    rig.run(3.0)
    assert rig.driver.last_tick.v_m_s == 0.0
    assert rig.driver.fault is None  # a timeout is not a latched fault
    rig.run(1.0, v=0.3)
    assert rig.driver.last_tick.v_m_s > 0.0


def test_feedback_watchdog_latches_until_reset(rig: Rig) -> None:
    rig.run(2.0, v=0.5)
    rig.sim.inject(silent=True)
    watchdog_s = rig.profile.limits.feedback_watchdog_s
    rig.run(watchdog_s + 0.04, v=0.5)
    fault = rig.driver.fault
    assert fault is not None and "no feedback" in fault
    rig.run(2.0, v=0.5)  # setpoints do not resume motion while latched
    assert rig.driver.last_tick is not None and rig.driver.last_tick.v_m_s == 0.0
    refusal = rig.driver.reset()
    assert refusal is not None and "no feedback" in refusal
    rig.sim.inject(silent=False)
    rig.run(0.1)
    assert rig.driver.reset() is None
    assert rig.driver.fault is None
    rig.run(0.2)
    assert rig.driver.last_tick.v_m_s == 0.0  # the old setpoint is gone
    rig.run(1.0, v=0.5)
    assert rig.driver.last_tick.v_m_s > 0.2


@pytest.mark.parametrize(
    ("kwargs", "text"),
    [({"fault_code": 0x10}, "fault bits 0x0010"), ({"estop": True}, "emergency stop")],
)
def test_unit_fault_latches(rig: Rig, kwargs: dict[str, object], text: str) -> None:
    rig.run(2.0, v=0.5)
    rig.sim.inject(**kwargs)  # type: ignore[arg-type]
    rig.run(0.2, v=0.5)
    fault = rig.driver.fault
    assert fault is not None and text in fault
    rig.sim.clear_faults()
    rig.run(3.0, v=0.5)
    assert rig.driver.last_tick is not None and rig.driver.last_tick.v_m_s == 0.0
    assert rig.driver.reset() is None


def test_fault_stop_is_harder_than_timeout_ramp(profile: Profile, make_rig: type[Rig]) -> None:
    def stop_time(fault: bool) -> float:
        r = make_rig(profile)
        try:
            r.run(3.0, v=1.0)
            if fault:
                r.sim.inject(fault_code=1)
            n = 0
            while r.driver.last_tick is not None and r.driver.last_tick.v_m_s > 0:
                r.cycle()
                n += 1
            return n * 0.02
        finally:
            r.close()

    assert stop_time(True) < stop_time(False)


def test_error_frame_latches(rig: Rig) -> None:
    rig.run(0.5)
    # SocketCAN delivers error frames past the ID filters; feed one straight to the listener.
    rig.driver.on_message_received(
        can.Message(arbitration_id=0x40, is_error_frame=True, is_extended_id=False)
    )
    assert rig.driver.fault is not None and "bus-off" in rig.driver.fault
    assert rig.driver.counters.error_frames == 1


def test_failed_send_latches(rig: Rig, monkeypatch: pytest.MonkeyPatch) -> None:
    rig.run(1.0, v=0.4)

    def fail(msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("No buffer space available")

    monkeypatch.setattr(rig.host_bus, "send", fail)
    rig.run(0.04, v=0.4)
    assert rig.driver.fault is not None and "send failed" in rig.driver.fault
    assert rig.driver.counters.send_errors >= 1


def test_bus_off_latches(rig: Rig, monkeypatch: pytest.MonkeyPatch) -> None:
    rig.run(0.5)
    monkeypatch.setattr(driver_module, "is_bus_off", lambda bus: True)
    rig.run(0.04)
    assert rig.driver.fault == "CAN bus-off"


def test_malformed_frames_are_counted_and_ignored(rig: Rig) -> None:
    rig.sim.inject(malformed_fraction=0.3, drop_fraction=0.1, delay_s=0.01)
    rig.run(6.0, v=0.6, omega=-0.1)
    assert rig.driver.fault is None
    assert rig.driver.counters.malformed > 0
    assert rig.driver.odometry.pose.distance_to(rig.sim.ground_truth) < 0.05


def test_unknown_id_is_counted(rig: Rig) -> None:
    rig.driver.on_message_received(
        can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\0" * 8)
    )
    assert rig.driver.counters.unknown_ids == 1
    assert rig.driver.fault is None


def test_handler_error_latches_instead_of_killing_the_receiver(
    rig: Rig, monkeypatch: pytest.MonkeyPatch
) -> None:
    def broken(*args: object) -> None:
        raise ZeroDivisionError("bug")

    monkeypatch.setattr(rig.driver.odometry, "update", broken)
    rig.run(0.1)
    assert rig.driver.counters.handler_errors > 0
    assert rig.driver.fault is not None and "ZeroDivisionError" in rig.driver.fault


def test_shutdown_ramps_sends_disable_and_closes(rig: Rig) -> None:
    rig.run(3.0, v=0.8)
    rig.driver.begin_shutdown("SIGTERM")
    cycles = 0
    while not rig.driver.disabled:
        rig.cycle()
        cycles += 1
        assert cycles < 200
    assert cycles * 0.02 < 2.0
    rig.sim.step(rig.clock.advance(rig.period_ns))
    assert not rig.sim.host_control
    codec = ProfileCodec(rig.profile)
    assert rig.driver.last_tick is not None and not rig.driver.last_tick.enable
    rig.driver.close()
    with pytest.raises(can.CanOperationError):
        rig.host_bus.send(codec.encode_command(0, 0, enable=False, counter=0))


def test_threaded_loop_receive_failure_latches_and_reset_recovers() -> None:
    """A failing receive (ENETDOWN of a downed link) latches; the receive thread keeps going,
    so once receiving works again an explicit reset brings feedback and motion back."""
    profile = load_profile("joyunit-x")
    clock = MonotonicClock()
    from robotstack.cli.joyunit import build_driver
    from robotstack.drivers.joyunit import JoyUnitSimulator
    from robotstack.drivers.joyunit.simulator import run_simulator

    host, unit = virtual_bus_pair()
    sim = JoyUnitSimulator(bus=unit, profile=profile, start_ns=clock.now_ns())
    stop = threading.Event()
    sim_thread = threading.Thread(target=run_simulator, args=(sim, clock, stop), daemon=True)
    sim_thread.start()
    driver = build_driver(bus=host, profile=profile, clock=clock)
    try:
        driver.start()
        driver.set_velocity(0.3, 0.0)
        assert _eventually(lambda: driver.counters.feedback > 10 and sim.host_control)
        assert driver.fault is None
        original_recv = host.recv

        def broken_recv(timeout: float | None = None) -> can.Message | None:
            raise can.CanOperationError("Network is down")

        host.recv = broken_recv  # type: ignore[method-assign]
        assert _eventually(lambda: driver.fault is not None)
        assert driver.fault is not None and "Network is down" in driver.fault
        assert driver.counters.receive_errors > 0
        host.recv = original_recv  # type: ignore[method-assign]
        feedback = driver.counters.feedback
        assert _eventually(lambda: driver.counters.feedback > feedback + 5)
        assert driver.fault is not None  # receiving again does not clear the latch by itself
        assert _eventually(lambda: driver.reset() is None)

        def moving() -> bool:
            driver.set_velocity(0.3, 0.0)  # refreshed as a follower does, within the timeout
            return driver.last_tick is not None and driver.last_tick.v_m_s > 0.05

        assert _eventually(moving), (driver.fault, driver.last_tick)
        assert driver.fault is None
    finally:
        driver.shutdown("test over", max_wait_s=2.0)
        stop.set()
        sim_thread.join(timeout=2.0)
        unit.shutdown()
    assert driver.disabled


def _eventually(condition: object, timeout_s: float = 10.0) -> bool:
    waiter = threading.Event()
    for _ in range(int(timeout_s / 0.01)):
        if condition():  # type: ignore[operator]
            return True
        waiter.wait(0.01)
    return False


def test_odometry_across_counter_wraparound(make_rig: type[Rig]) -> None:
    profile = load_profile("joyunit-x")
    modulus = profile.feedback.count_modulus
    assert modulus is not None
    rig = make_rig(profile, initial_counts=(modulus - 200, modulus - 50))
    try:
        rig.run(10.0, v=1.0, omega=-0.1)
        per_rev = profile.geometry.counts_per_wheel_rev
        assert per_rev is not None
        metres_per_wrap = modulus / per_rev * math.tau * profile.geometry.wheel_radius_m
        assert rig.sim.distance_m > 2 * metres_per_wrap  # each counter wrapped at least twice
        assert rig.driver.odometry.counters.rejected_jumps == 0
        assert rig.driver.odometry.pose.distance_to(rig.sim.ground_truth) < 0.01
    finally:
        rig.close()


def test_realtime_priority_applies_to_driver_threads_only() -> None:
    import os

    from robotstack.cli.joyunit import build_driver
    from robotstack.errors import ConfigError

    profile = load_profile("joyunit-x")
    host, unit = virtual_bus_pair()
    driver = build_driver(bus=host, profile=profile, clock=MonotonicClock())
    try:
        with pytest.raises(ConfigError, match="realtime_priority"):
            driver.start(realtime_priority=0)
        before = os.sched_getscheduler(0)
        try:
            driver.start(realtime_priority=5)
        except ConfigError as exc:
            pytest.skip(f"not permitted here: {exc}")
        thread = driver._thread
        assert thread is not None and thread.native_id is not None
        assert os.sched_getscheduler(thread.native_id) == os.SCHED_FIFO
        assert os.sched_getscheduler(0) == before
    finally:
        driver.shutdown("test over", max_wait_s=0.5)
        unit.shutdown()
