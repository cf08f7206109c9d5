from __future__ import annotations

import threading
from pathlib import Path

import cv2
import numpy as np
import pytest
from zed2_fakes import FakeCamera, FakeCapture

from robotstack.clock import ManualClock, MonotonicClock
from robotstack.drivers.zed2.capture import (
    Backoff,
    CaptureError,
    CaptureLoop,
    CaptureSettings,
    CaptureThread,
)
from robotstack.drivers.zed2.live import LiveStereoSource
from robotstack.drivers.zed2.modes import MODES
from robotstack.drivers.zed2.pipeline import RectifierFor
from robotstack.drivers.zed2.zed_conf import ZedFactoryCalibration

VGA = MODES["VGA"]
SETTINGS = CaptureSettings(VGA.width, VGA.height, 30)
START_NS = 1_000_000_000


@pytest.fixture
def clock() -> ManualClock:
    return ManualClock(START_NS)


@pytest.fixture
def camera(clock: ManualClock) -> FakeCamera:
    image = np.random.default_rng(7).integers(0, 256, (VGA.height, VGA.width), dtype=np.uint8)
    return FakeCamera(clock, image)


def _loop(
    camera: FakeCamera, clock: ManualClock, *, backoff: Backoff | None = None, stale_s: float = 0.5
) -> CaptureLoop:
    return CaptureLoop(
        camera.factory, SETTINGS, clock=clock, source="fake", backoff=backoff,
        stale_after_s=stale_s,
    )  # fmt: skip


def test_configure_sets_width_before_height_then_fps(
    camera: FakeCamera, clock: ManualClock
) -> None:
    loop = _loop(camera, clock)
    assert loop.step() == 0.0
    log = camera.captures[0].set_log
    assert log.index(cv2.CAP_PROP_FOURCC) < log.index(cv2.CAP_PROP_FRAME_WIDTH)
    assert log.index(cv2.CAP_PROP_FRAME_WIDTH) < log.index(cv2.CAP_PROP_FRAME_HEIGHT)
    assert log.index(cv2.CAP_PROP_FRAME_HEIGHT) < log.index(cv2.CAP_PROP_FPS)
    accepted = loop.status.accepted
    assert accepted is not None
    assert (accepted.width, accepted.height, accepted.fps) == (1344, 376, 30.0)
    assert accepted.fourcc == "YUYV" and accepted.convert_rgb is False


def test_a_device_that_takes_another_size_is_reported(
    camera: FakeCamera, clock: ManualClock
) -> None:
    camera.accept_size = (1280, 720)
    loop = _loop(camera, clock)
    assert loop.step() > 0
    status = loop.status
    assert not status.connected and status.captured == 0
    assert status.last_error is not None
    assert "accepted 1280x720, not the requested 1344x376" in status.last_error
    assert camera.captures[0].released


def test_only_the_newest_frame_is_kept(camera: FakeCamera, clock: ManualClock) -> None:
    loop = _loop(camera, clock)
    for _ in range(3):
        loop.step()
    frame = loop.take()
    assert frame is not None and frame.sequence == 3
    assert loop.take() is None  # never the same frame twice
    assert loop.status.dropped == 2 and loop.status.delivered == 1
    loop.step()
    again = loop.take()
    assert again is not None and again.sequence == 4 and again.stamp_ns > frame.stamp_ns
    assert loop.status.dropped == 2


def test_stamps_come_from_the_buffer_time(camera: FakeCamera, clock: ManualClock) -> None:
    loop = _loop(camera, clock)
    loop.step()
    frame = loop.take()
    assert frame is not None and frame.original_stamp_ns is not None
    grab_ns = clock.now_ns()
    # The first sample learns the offset (stack - device) from the receive time.
    assert frame.stamp_ns <= grab_ns
    assert frame.original_stamp_ns == pytest.approx(
        grab_ns - camera.latency_ns + camera.device_offset_ns, abs=1_000
    )
    loop.step()
    second = loop.take()
    assert second is not None and second.original_stamp_ns is not None
    # Later frames keep the device's spacing, in the stack clock.
    assert second.stamp_ns - frame.stamp_ns == pytest.approx(
        second.original_stamp_ns - frame.original_stamp_ns, abs=1_000
    )
    assert loop.status.fallback_stamps == 0


def test_grab_time_is_the_fallback(camera: FakeCamera, clock: ManualClock) -> None:
    camera.pos_msec_override = 0.0
    loop = _loop(camera, clock)
    loop.step()
    frame = loop.take()
    assert frame is not None
    assert frame.original_stamp_ns is None and frame.stamp_ns == clock.now_ns()
    assert loop.status.fallback_stamps == 1


def test_skipped_device_frames_are_counted_as_missed(
    camera: FakeCamera, clock: ManualClock
) -> None:
    loop = _loop(camera, clock)
    loop.step()
    camera.skip_next = 2
    loop.step()
    assert loop.status.missed == 2


def test_unplug_retries_with_backoff_and_reports(camera: FakeCamera, clock: ManualClock) -> None:
    loop = _loop(camera, clock, backoff=Backoff(initial_s=0.1, factor=2.0, max_s=0.3))
    loop.step()
    assert loop.take() is not None
    camera.plugged = False
    assert loop.step() == pytest.approx(0.1)
    status = loop.status
    assert not status.connected and status.failures == 1
    assert status.last_error is not None and "grab failed" in status.last_error
    assert status.failing_since_ns == clock.now_ns()
    assert camera.captures[0].released
    # Before the back-off is over nothing is opened.
    assert loop.step() == pytest.approx(0.1)
    assert camera.opens == 1
    clock.advance_s(0.1)
    assert loop.step() == pytest.approx(0.2)  # open fails: device absent; back-off doubles
    assert camera.opens == 2
    clock.advance_s(0.2)
    assert loop.step() == pytest.approx(0.3)  # capped
    assert loop.take() is None  # downstream sees the gap, not the old frame again
    camera.plugged = True
    clock.advance_s(0.3)
    assert loop.step() == 0.0
    status = loop.status
    assert status.connected and status.reconnects == 1 and status.failing_since_ns is None
    frame = loop.take()
    assert frame is not None and frame.sequence == 2


def test_a_frame_left_over_from_a_stall_is_not_handed_out(
    camera: FakeCamera, clock: ManualClock
) -> None:
    loop = _loop(camera, clock, stale_s=0.5)
    loop.step()
    clock.advance_s(0.6)
    assert loop.take() is None
    assert loop.status.stale == 1 and loop.status.delivered == 0


@pytest.fixture
def rectifier_for(conf_path: Path) -> RectifierFor:
    return ZedFactoryCalibration(conf_path).rectifier


def test_live_source_delivers_rectified_frames_and_raises_on_a_long_outage(
    camera: FakeCamera, clock: ManualClock, rectifier_for: RectifierFor
) -> None:
    loop = _loop(camera, clock)
    source = LiveStereoSource(
        loop,
        rectifier_for,
        clock=clock,
        give_up_after_s=1.0,
        synchronous_wait=clock.advance_s,
        color=True,
    )
    expected_left, expected_right = rectifier_for(VGA.eye_size).rectify(
        camera.image[:, :672], camera.image[:, 672:]
    )
    first = source.read()
    assert first is not None
    np.testing.assert_array_equal(first.left, expected_left)
    np.testing.assert_array_equal(first.right, expected_right)
    assert first.calibration == source.calibration
    assert first.color_left is not None and first.color_left.shape == (376, 672, 3)
    second = source.read()
    assert second is not None and second.sequence > first.sequence
    assert second.stamp_ns > first.stamp_ns
    camera.plugged = False
    with pytest.raises(
        CaptureError, match=r"no frame for 1\.\d s \(fake: cannot open.*failures, retrying"
    ):
        source.read()
    camera.plugged = True
    clock.advance_s(2.0)  # the longest back-off: the next step re-opens
    third = source.read()
    assert third is not None and third.sequence == second.sequence + 1
    assert third.stamp_ns - second.stamp_ns > 1_000_000_000  # the gap is visible
    source.close()
    assert source.read() is None
    source.close()


def test_capture_thread_runs_a_real_loop_and_stops(
    camera: FakeCamera, rectifier_for: RectifierFor
) -> None:
    """Threaded, against a fake device that paces itself with an Event (no timing asserts)."""
    pace = threading.Event()
    clock = ManualClock(START_NS)
    camera.clock = clock

    def factory() -> FakeCapture:
        capture = camera.factory()
        grab = capture.grab

        def paced_grab() -> bool:
            pace.wait(0.002)
            return grab()

        capture.grab = paced_grab  # type: ignore[method-assign]
        return capture

    loop = CaptureLoop(factory, SETTINGS, clock=clock, source="fake", stale_after_s=10.0)
    source = LiveStereoSource(loop, rectifier_for, clock=clock, give_up_after_s=60.0)
    sequences = [frame.sequence for frame in (source.read() for _ in range(5)) if frame]
    source.close()
    assert len(sequences) == 5 and sequences == sorted(set(sequences))
    assert camera.captures[-1].released
    status = loop.status
    assert status.delivered == 5 and status.captured >= 5
    accounted = status.delivered + status.dropped + status.stale
    assert accounted <= status.captured <= accounted + 1  # at most one frame still waiting


def test_thread_isolates_a_backend_that_raises() -> None:
    calls: list[int] = []

    def factory() -> FakeCapture:
        calls.append(1)
        raise RuntimeError("driver exploded")

    loop = CaptureLoop(factory, SETTINGS, clock=MonotonicClock(), source="broken",
                       backoff=Backoff(initial_s=0.01, max_s=0.01))  # fmt: skip
    thread = CaptureThread(loop)
    thread.start()
    done = threading.Event()
    while loop.status.failures < 2:
        done.wait(0.01)
    thread.stop()
    assert loop.status.last_error is not None and "driver exploded" in loop.status.last_error
    assert len(calls) >= 2


def test_live_source_raises_when_every_frame_arrives_stale(
    camera: FakeCamera, clock: ManualClock, rectifier_for: RectifierFor
) -> None:
    camera.retrieve_delay_ns = 800_000_000  # each buffer is 0.8 s old once it is handed over
    loop = _loop(camera, clock, stale_s=0.5)
    source = LiveStereoSource(
        loop, rectifier_for, clock=clock, give_up_after_s=1.0, synchronous_wait=clock.advance_s
    )
    with pytest.raises(CaptureError, match="frames discarded as older than stale_s"):
        source.read()
    assert loop.status.stale > 0 and loop.status.delivered == 0
    source.close()
