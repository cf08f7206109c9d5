"""Clock domains at the runtime's boundaries.

SocketCAN stamps frames with the kernel's wall clock; an NTP step moves that clock by any amount
while the stack's monotonic clock runs on. The driver maps each frame into the stack clock
(StampMapper) and keeps the original: here frames whose wall-clock stamps jump by an hour,
either way, in the middle of a drive must leave the odometry, the feedback watchdog and the
selector's steps undisturbed. Also: camera frames from a recording are shifted onto the stack
clock and paced, live frames are taken as stamped.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from navigation_scripted import PERIOD_NS, TickSource, build, load

from robotstack.clock import NS_PER_S, ManualClock
from robotstack.drivers.joyunit.bus import open_bus
from robotstack.drivers.joyunit.codec import ProfileCodec
from robotstack.estimate import PoseEstimate
from robotstack.geometry import Pose2D
from robotstack.runtime.localization_loop import FramePacer
from robotstack.selection.trace import SelectionStatus
from robotstack.stereo import StereoFrame

SPEED_M_S = 0.5
WALL_START_S = 1_765_500_000.0  # a wall-clock epoch stamp, as the kernel gives
JUMP_AT_CYCLE = 60


@pytest.mark.parametrize("jump_s", [3600.0, -3600.0])
def test_wall_clock_step_leaves_odometry_and_selection_alone(tmp_path: Path, jump_s: float) -> None:
    clock = ManualClock(5 * NS_PER_S)
    start_ns = clock.now_ns()

    def truth() -> Pose2D:
        return Pose2D(SPEED_M_S * (clock.now_ns() - start_ns) / NS_PER_S, 0.0, 0.0)

    cfg = load(tmp_path, simulator=False)
    runtime, _ = build(cfg, clock, truth)
    driver = runtime.drive.driver
    codec = ProfileCodec(runtime.drive.profile)
    geometry = runtime.drive.profile.geometry
    counts_per_m = geometry.counts_per_wheel_rev / (math.tau * geometry.wheel_radius_m)
    unit = open_bus(
        interface="virtual",
        channel=cfg.can.channel,
        ignore_config=True,
        receive_own_messages=False,
        preserve_timestamps=True,
    )
    originals: list[int | None] = []
    driver.callbacks.append(lambda sample, _estimate: originals.append(sample.original_stamp_ns))
    odometry: list[PoseEstimate] = []
    steps = []
    try:
        for cycle in range(150):
            clock.advance(PERIOD_NS)
            elapsed_s = (clock.now_ns() - start_ns) / NS_PER_S
            wall_s = WALL_START_S + elapsed_s + (jump_s if cycle >= JUMP_AT_CYCLE else 0.0)
            counts = round(SPEED_M_S * elapsed_s * counts_per_m)
            unit.send(codec.encode_feedback_counts(counts, counts, stamp_s=wall_s))
            runtime.control.step(clock.now_ns())
            if runtime.navigator.last_odometry is not None:  # from the second sample on
                odometry.append(runtime.navigator.last_odometry)
            step = runtime.navigator.last_step  # a frame's selector step runs in the next cycle
            if step is not None and (not steps or steps[-1] is not step):
                steps.append(step)
            if cycle % 5 == 0:
                runtime.localization.step()
    finally:
        unit.shutdown()
        runtime.close()

    # odometry: stamps advance one period per cycle and never lag the stack clock
    assert len(odometry) >= 148
    stamps = np.array([e.stamp_ns for e in odometry], dtype=np.int64)
    assert np.all(np.diff(stamps) == PERIOD_NS)
    xs = np.array([e.pose.x for e in odometry if e.pose is not None])
    assert np.allclose(np.diff(xs), SPEED_M_S * PERIOD_NS / NS_PER_S, atol=2e-4)
    # the originals keep the jump; the mapper re-learned the offset once
    jumps = np.diff(np.array(originals, dtype=np.int64))
    assert abs(jumps.max() if jump_s > 0 else jumps.min()) > 3000 * NS_PER_S
    assert driver.stamps.resyncs == 1
    # no watchdog trip, no fault; every selector step after warm-up selected a map
    assert runtime.drive.supervisor.trips == []
    statuses = [s.selection.status for s in steps if s is not None]
    first = statuses.index(SelectionStatus.SELECTED)
    assert first <= 4 and all(s is SelectionStatus.SELECTED for s in statuses[first:])
    step_stamps = np.diff([s.stamp_ns for s in steps if s is not None])
    assert np.all(step_stamps == 5 * PERIOD_NS)


def test_frames_of_a_recording_are_shifted_onto_the_stack_clock() -> None:
    pacer = FramePacer(replay=True)
    now = 100 * NS_PER_S
    # a recording stamped from 0: shifted by its first offset, so frame k lies k·66 ms ahead
    assert pacer.place(0, now) == now
    assert pacer.place(66_000_000, now + 1_000_000) == now + 66_000_000
    assert pacer.offset_ns == now


def test_frames_of_a_live_source_are_taken_as_stamped() -> None:
    pacer = FramePacer(replay=False)
    now = 100 * NS_PER_S
    stale = now - 3 * NS_PER_S  # a first frame that waited 3 s in the driver's buffers
    assert pacer.place(stale, now) == stale
    assert pacer.place(now - 30_000_000, now) == now - 30_000_000


def test_replay_slower_than_the_recording_drops_frames(tmp_path: Path) -> None:
    clock = ManualClock(5 * NS_PER_S)
    runtime, source = build(load(tmp_path), clock)
    runtime.localization.pacer = FramePacer(replay=True)
    recorded = iter(range(0, 10**10, 100_000_000))  # a recording at 10 Hz, stamped from 0

    def read() -> StereoFrame:
        frame = TickSource.read(source)
        assert frame is not None
        return dataclasses.replace(frame, stamp_ns=next(recorded))

    source.read = read  # type: ignore[method-assign]
    try:
        assert runtime.localization.step() is not None  # frame 0 defines the offset
        clock.advance(500_000_000)  # localization took 0.5 s: frames 1-3 are history
        assert [runtime.localization.step() for _ in range(3)] == [None] * 3
        assert runtime.localization.frames_skipped == 3
        step = runtime.localization.step()  # frame 4 is 100 ms behind: within the allowed lag
        assert step is not None and step.stamp_ns == clock.now_ns() - 100_000_000
    finally:
        runtime.close()
