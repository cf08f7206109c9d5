"""The runtime's stop cases, closed loop with the Joy Unit simulator on the virtual bus, driven
cycle by cycle on a manual clock: it follows once localized, and stops within one control cycle
when the selected localizer is lost or every map is invalid, stops when the camera goes silent,
ends or fails, latches a drive fault, and ramps down, disables and closes on a stop request."""

from __future__ import annotations

from pathlib import Path

import pytest
from navigation_scripted import PERIOD_NS, WORLD, build, load, run

from robotstack.clock import ManualClock
from robotstack.runtime.localization_loop import CameraState
from robotstack.runtime.navigation import NavigationRuntime
from robotstack.runtime.navigator import NavState


@pytest.fixture
def clock() -> ManualClock:
    return ManualClock(1_000_000_000)


@pytest.fixture
def following(tmp_path: Path, clock: ManualClock):  # type: ignore[no-untyped-def]
    """A runtime that has been following the line for 2 s."""
    runtime, source = build(load(tmp_path), clock)
    commands = run(runtime, clock, 100)
    assert commands[-1].state is NavState.FOLLOWING, commands[-1].reason
    yield runtime, source
    runtime.close()


def test_follows_the_line_once_localized(following) -> None:  # type: ignore[no-untyped-def]
    runtime, _ = following
    status = runtime.status()
    assert status.state == "following" and status.selected in ("map1", "map2")
    assert status.valid == ("map1", "map2")
    assert runtime.control.last_tick is not None and runtime.control.last_tick.v_m_s > 0.1
    truth = runtime.drive.simulator.ground_truth
    assert truth.x > 0.2 and abs(truth.y) < 0.05
    # map→odom: the pose used for control is the simulator's truth, propagated by odometry
    pose = runtime.control.last_command.pose
    assert pose is not None and abs(pose.x - truth.x) < 0.05


def test_selected_localizer_lost_stops_within_one_cycle(following, clock) -> None:  # type: ignore[no-untyped-def]
    runtime, _ = following
    WORLD.lost = {"map1", "map2"}
    clock.advance(PERIOD_NS)
    runtime.control.step(clock.now_ns())
    runtime.localization.step()  # the localization step that sees the loss
    clock.advance(PERIOD_NS)
    command = runtime.control.step(clock.now_ns())  # the very next cycle
    assert command.state is NavState.NOT_LOCALIZED and command.v_m_s == 0.0
    assert command.omega_rad_s == 0.0
    assert "no_valid_map" in runtime.status().reason


def test_losing_one_map_keeps_following_on_the_other(following, clock) -> None:  # type: ignore[no-untyped-def]
    runtime, _ = following
    selected = runtime.status().selected
    WORLD.lost = {selected}
    commands = run(runtime, clock, 30)
    assert all(c.state is NavState.FOLLOWING for c in commands[5:])
    assert runtime.status().selected != selected


def test_all_maps_invalid_stops(following, clock) -> None:  # type: ignore[no-untyped-def]
    runtime, _ = following
    WORLD.lost = {"map1"}
    WORLD.initializing = {"map2"}  # neither map has a pose any more
    clock.advance(PERIOD_NS)
    runtime.control.step(clock.now_ns())
    runtime.localization.step()
    clock.advance(PERIOD_NS)
    command = runtime.control.step(clock.now_ns())
    assert command.v_m_s == 0.0 and command.state is NavState.NOT_LOCALIZED
    # the selector re-initializes (SelectorParams.on_empty "reinit"): the maps that went missing
    # are valid again but not yet compared, so nothing is selected until they have full windows
    assert runtime.status().selected is None


def test_a_map_that_disagrees_with_odometry_is_dropped(following, clock) -> None:  # type: ignore[no-untyped-def]
    runtime, _ = following
    # map1 jumps 6 m sideways: far from map2 and its motion disagrees with odometry (Alg. 1)
    WORLD.offset_m = {"map1": 6.0}
    commands = run(runtime, clock, 10)
    status = runtime.status()
    assert status.valid == ("map2",) and status.selected == "map2"
    assert commands[-1].state is NavState.FOLLOWING


def test_silent_camera_stops_once_the_pose_is_too_old(following, clock) -> None:  # type: ignore[no-untyped-def]
    runtime, _ = following
    commands = run(runtime, clock, 25, camera=False)  # 0.5 s without a frame; max age 0.3 s
    states = [c.state for c in commands]
    first_stale = states.index(NavState.POSE_STALE)
    assert all(s is NavState.FOLLOWING for s in states[:first_stale])
    assert first_stale * PERIOD_NS <= 0.3e9  # the last fix was at most one frame before
    assert all(c.v_m_s == 0.0 for c in commands[first_stale:])
    assert runtime.status().state == "pose_stale"


def test_camera_stream_end_stops_at_once_and_ends_the_run(following, clock) -> None:  # type: ignore[no-untyped-def]
    runtime, source = following
    source.ended = True
    assert runtime.localization.step() is None
    assert runtime.localization.camera.state is CameraState.ENDED
    clock.advance(PERIOD_NS)
    command = runtime.control.step(clock.now_ns())
    assert command.v_m_s == 0.0 and command.reason == "camera stream ended"
    assert runtime.stop_reason == "camera stream ended"
    _ramp_to_disabled(runtime, clock)


def test_camera_failure_stops_with_the_error(following, clock) -> None:  # type: ignore[no-untyped-def]
    runtime, source = following
    source.fail = OSError("device unplugged")
    assert runtime.localization.step() is None
    clock.advance(PERIOD_NS)
    command = runtime.control.step(clock.now_ns())
    assert command.v_m_s == 0.0 and "device unplugged" in command.reason
    assert "device unplugged" in runtime.status().camera


def test_drive_fault_stops_and_latches(following, clock) -> None:  # type: ignore[no-untyped-def]
    runtime, _ = following
    simulator = runtime.drive.simulator
    simulator.inject(fault_code=0x4)
    speeds = []
    for _ in range(60):
        clock.advance(PERIOD_NS)
        runtime.control.step(clock.now_ns())
        speeds.append(runtime.control.last_tick.v_m_s)
        if _ % 5 == 0:
            runtime.localization.step()
    status = runtime.status()
    assert status.state == "fault" and status.fault is not None and "fault" in status.fault
    assert speeds[-1] == 0.0
    simulator.clear_faults()  # the unit recovers, but the latch holds until an explicit reset
    run(runtime, clock, 30)
    assert runtime.status().state == "fault" and runtime.control.last_tick.v_m_s == 0.0


def test_explicit_reset_resumes_only_once_the_drive_is_healthy(following, clock) -> None:  # type: ignore[no-untyped-def]
    runtime, _ = following
    simulator = runtime.drive.simulator
    runtime.request_reset()
    run(runtime, clock, 1)
    assert runtime.status().reset == "nothing to reset: no fault latched"
    simulator.inject(fault_code=0x4)
    run(runtime, clock, 30)
    assert runtime.status().state == "fault"
    runtime.request_reset()  # the unit still reports the fault: it latches again
    run(runtime, clock, 30)
    assert runtime.status().reset.startswith("cleared: ")
    assert runtime.status().state == "fault" and runtime.control.last_tick.v_m_s == 0.0
    simulator.clear_faults()
    simulator.inject(silent=True)
    run(runtime, clock, 30)
    runtime.request_reset()  # no feedback: refused
    run(runtime, clock, 1)
    assert runtime.status().reset.startswith("refused: no feedback from the drive")
    simulator.inject(silent=False)
    run(runtime, clock, 5)
    runtime.request_reset()
    commands = run(runtime, clock, 100)
    assert runtime.status().reset.startswith("cleared: ")
    assert runtime.drive.driver.fault is None
    assert commands[-1].state is NavState.FOLLOWING
    assert runtime.control.last_tick.v_m_s > 0.1  # moving again, through the smoother's ramp


def test_drive_silence_trips_the_watchdog(following, clock) -> None:  # type: ignore[no-untyped-def]
    runtime, _ = following
    runtime.drive.simulator.inject(silent=True)
    run(runtime, clock, 20)
    fault = runtime.status().fault
    assert fault is not None and "no feedback" in fault


def _ramp_to_disabled(runtime: NavigationRuntime, clock: ManualClock) -> int:
    for cycle in range(200):
        clock.advance(PERIOD_NS)
        runtime.control.step(clock.now_ns())
        if runtime.drive.driver.disabled:
            return cycle
    raise AssertionError("the drive was never disabled")


def test_stop_request_ramps_down_disables_and_closes(following, clock) -> None:  # type: ignore[no-untyped-def]
    runtime, _ = following
    v_before = runtime.control.last_tick.v_m_s
    runtime.request_stop("signal SIGTERM")
    cycles = _ramp_to_disabled(runtime, clock)
    # hard stop profile: 1.5 m/s² from ~0.5 m/s takes well under a second
    assert cycles * PERIOD_NS < 1.0e9, (v_before, cycles)
    assert runtime.control.last_tick.enable is False and runtime.status().state == "shutdown"
    summary = runtime.close()
    assert summary.reason == "signal SIGTERM"
    assert runtime.localization.source.closed


def test_a_repeated_frame_stamp_is_skipped(following, clock) -> None:  # type: ignore[no-untyped-def]
    runtime, _ = following
    clock.advance(PERIOD_NS)
    runtime.control.step(clock.now_ns())
    assert runtime.localization.step() is not None
    # same clock, same stamp: the selector needs a new one
    assert runtime.localization.step() is None
    localization = runtime.localization
    assert localization.frames_skipped == 1 and localization.camera.state is CameraState.RUNNING


def test_a_failing_selection_step_stops_the_chair(following, clock, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    runtime, _ = following

    def broken(*args: object) -> None:
        raise ValueError("selector bug")

    monkeypatch.setattr(runtime.navigator.selector, "step", broken)
    clock.advance(PERIOD_NS)
    runtime.control.step(clock.now_ns())
    assert runtime.localization.step() is None  # localized, but its selector step failed
    assert runtime.localization.camera.state is CameraState.FAILED
    clock.advance(PERIOD_NS)
    command = runtime.control.step(clock.now_ns())
    assert command.v_m_s == 0.0 and "localization step failed" in command.reason
    assert "selector bug" in command.reason
    summary = runtime.summary()
    assert summary.failed and "selector bug" in summary.camera


def test_a_failing_control_loop_stops_and_disables(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    from robotstack.clock import MonotonicClock

    runtime, _ = build(load(tmp_path), MonotonicClock())

    def broken(now_ns: int) -> None:
        raise RuntimeError("follower bug")

    monkeypatch.setattr(runtime.navigator, "command", broken)
    runtime.start()
    assert runtime.wait(10.0)
    summary = runtime.close()
    assert summary.failed and "control loop failed: RuntimeError: follower bug" in summary.faults
    assert runtime.drive.driver.disabled


class _BlockingLocalizer:
    """Localization that takes as long as the test says (released by ``go``)."""

    def __init__(self) -> None:
        import threading

        self.entered = threading.Event()
        self.go = threading.Event()

    def localize(self, stamp_ns: int, frame: object) -> dict:  # type: ignore[type-arg]
        self.entered.set()
        self.go.wait(10.0)
        return {}

    def close(self) -> None:
        self.go.set()


def test_control_loop_runs_on_while_localization_blocks(tmp_path: Path) -> None:
    from robotstack.clock import MonotonicClock

    runtime, _ = build(load(tmp_path), MonotonicClock())
    blocking = _BlockingLocalizer()
    runtime.localization.localizer = blocking
    runtime.start()
    try:
        assert blocking.entered.wait(10.0)
        before = runtime.control.cycles
        assert not runtime.wait(1.0)  # one second with the camera thread stuck in localization
        during = runtime.control.cycles - before
        assert during >= 10, during  # nominally 50: generous for a loaded machine
        assert (
            runtime.control.last_command is not None and runtime.control.last_command.v_m_s == 0.0
        )
        assert runtime.drive.driver.counters.sent >= runtime.control.cycles
    finally:
        blocking.go.set()
        runtime.close()
