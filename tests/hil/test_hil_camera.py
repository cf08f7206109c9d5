"""The ZED2 capture path against the kernel's vivid V4L2 driver.

Each test opens the source as the stack does, ``robotstack.sources.open_source`` with a
``zed2:/dev/videoN?...`` spec (an explicit node: discovery rightly skips vivid, it is no ZED),
so V4L2 open, YUYV at the ZED2 side-by-side size, raw buffers, the Y-plane grayscale path,
rectification, the freshest-frame thread and the buffer stamps all run against a kernel driver.
vivid's HDMI input (3) takes every ZED2 size; its fault controls break the stream.

Skipped where vivid is absent; run them with ``tools/hil-run``.
"""

from __future__ import annotations

import contextlib
import itertools
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeAlias
from urllib.parse import urlencode

import numpy as np
import pytest

from robotstack.clock import MonotonicClock
from robotstack.drivers.zed2.capture import CaptureError
from robotstack.drivers.zed2.live import LiveStereoSource
from robotstack.drivers.zed2.modes import MODES
from robotstack.sources import open_source
from robotstack.stereo import StereoFrame

# Fixture types live in tests/hil/conftest.py, which is not importable as a module.
HilTiming: TypeAlias = Any
VividDevice: TypeAlias = Any

pytestmark = pytest.mark.hil

CALIBRATION = Path(__file__).resolve().parent / "data" / "SN1000.conf"
HDMI_INPUT = 3
#: ZED2 modes with a rate each allows (vivid's HDMI input delivers 60 fps whatever is asked).
MODE_RATES = [("HD2K", 15), ("HD1080", 30), ("HD720", 60), ("VGA", 60)]
#: vivid's test_pattern "75% Colorbar" (the default): eight bars of falling luma, left to right.
COLORBAR, MOVE_LEFT, NO_MOVEMENT = 0, 1, 3

OpenVivid: TypeAlias = Callable[..., LiveStereoSource]


@pytest.fixture
def open_vivid(vivid_device: VividDevice, hil_timing: HilTiming) -> Iterator[OpenVivid]:
    """``open_vivid(mode, fps, **params)``: the stack's ``zed2:`` source on the vivid node."""
    sources: list[LiveStereoSource] = []
    vivid_device.select_input(HDMI_INPUT)
    vivid_device.set_control("test_pattern", COLORBAR)

    def open_(mode: str, fps: int, **params: float) -> LiveStereoSource:
        query = {
            "mode": mode,
            "fps": fps,
            "calib": str(CALIBRATION),
            "stale_s": max(0.5, hil_timing.timeout(0.25)),
            "give_up_s": hil_timing.timeout(5),
            **params,
        }
        source = open_source(f"zed2:{vivid_device.path}?{urlencode(query)}", clock=MonotonicClock())
        assert isinstance(source, LiveStereoSource)
        sources.append(source)
        return source

    yield open_
    for source in sources:
        source.close()
    vivid_device.set_control("horizontal_movement", NO_MOVEMENT)


def read(source: LiveStereoSource) -> StereoFrame:
    frame = source.read()
    assert frame is not None, "the source closed"
    return frame


def assert_never_frozen(frames: list[StereoFrame]) -> None:
    """Every frame handed out is a new exposure: later sequence, stamps and buffer time."""
    for prev, cur in itertools.pairwise(frames):
        assert cur.sequence > prev.sequence
        assert cur.stamp_ns > prev.stamp_ns
        assert cur.original_stamp_ns is not None and prev.original_stamp_ns is not None
        assert cur.original_stamp_ns > prev.original_stamp_ns


def bar_lumas(frame: StereoFrame) -> list[float]:
    """Median gray level at the middle of each of the eight colour bars of vivid's picture.

    vivid draws its picture (here 640 px wide) at the top left of a larger frame and leaves the
    rest black (0), so the picture lies in the left eye: its extent is found where the gray
    level is above 8 (the black bar is 16)."""
    eye = frame.left
    rows = np.flatnonzero(eye[:, 20] > 8)
    assert rows.size, "the left eye is black: no picture in the left half"
    row = int(rows[0] + rows[-1]) // 2
    width = int(np.flatnonzero(eye[row] > 8)[-1]) + 1
    lumas = []
    for i in range(8):
        col = round((i + 0.5) * width / 8)
        lumas.append(float(np.median(eye[row - 4 : row + 5, col - 4 : col + 5])))
    return lumas


@pytest.mark.parametrize(("mode", "fps"), MODE_RATES, ids=[m for m, _ in MODE_RATES])
def test_capture_path_at_each_zed2_mode(
    open_vivid: OpenVivid, hil_timing: HilTiming, mode: str, fps: int
) -> None:
    spec = MODES[mode]
    source = open_vivid(mode, fps)
    frames = [read(source) for _ in range(2)]
    # drops counted from here on include every frame captured after the next one handed out
    dropped_before = source.loop.status.dropped
    frames.append(read(source))
    now_ns = time.monotonic_ns()
    status = source.loop.status

    accepted = status.accepted
    assert accepted is not None
    assert (accepted.width, accepted.height, accepted.fourcc) == (spec.width, spec.height, "YUYV")
    assert not accepted.convert_rgb  # raw YUYV buffers, gray taken from the Y samples
    assert status.fallback_stamps == 0  # every frame carries its V4L2 buffer time
    for frame in frames:
        assert frame.left.shape == frame.right.shape == (spec.height, spec.eye_width)
        assert frame.left.dtype == frame.right.dtype == np.uint8
        calib = frame.calibration
        assert (calib.width, calib.height) == spec.eye_size
        assert calib.baseline_m == pytest.approx(0.1199, rel=0.05)
    assert_never_frozen(frames)
    # V4L2 buffer stamps are CLOCK_MONOTONIC (kept as original_stamp_ns).
    last_original = frames[-1].original_stamp_ns
    assert last_original is not None
    assert 0 <= now_ns - last_original < hil_timing.timeout(2) * 1e9

    # Y samples (not U/V, not a BGR conversion gone wrong), left half = left eye: the 75%
    # colour bars' luma falls bar by bar (white, yellow, cyan, green, magenta, red, blue, black).
    lumas = bar_lumas(frames[-1])
    assert all(a - b > 5 for a, b in itertools.pairwise(lumas)), lumas
    assert lumas[-1] > 8  # the black bar, at video black (16), still inside the picture
    assert int(frames[-1].right.max()) <= 8  # vivid's picture is all in the left half

    # The capture thread keeps only the freshest frame: frames nobody took are dropped.
    seen = frames[-1].sequence
    hil_timing.wait_until(lambda: source.loop.status.captured >= seen + 3, 10, "more frames")
    fresh = read(source)
    assert fresh.sequence >= seen + 3
    # seen + 1 and seen + 2 were captured after seen was handed out and never taken
    assert source.loop.status.dropped >= dropped_before + 2


def read_until(
    source: LiveStereoSource, done: Callable[[], bool], hil_timing: HilTiming, what: str
) -> list[StereoFrame]:
    """Frames read until ``done()`` holds after one, plus one more (captured after it)."""
    frames: list[StereoFrame] = []
    deadline = time.monotonic() + hil_timing.timeout(10)
    while not (frames and done()):
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        frames.append(read(source))
    frames.append(read(source))
    return frames


def test_vivid_faults_are_reported_retried_and_seen_as_gaps(
    open_vivid: OpenVivid,
    vivid_device: VividDevice,
    hil_timing: HilTiming,
    record_property: Callable[[str, object], None],
) -> None:
    vivid_device.set_control("horizontal_movement", MOVE_LEFT)  # every exposure differs
    source = open_vivid("VGA", 60, give_up_s=hil_timing.timeout(1.0))
    loop = source.loop
    frames = [read(source) for _ in range(3)]
    period_ns = 1e9 / 60

    for control in ("disconnect", "inject_fatal_streaming_error", "inject_v4l2_buf_flag_error"):
        before = loop.status
        vivid_device.set_control(control, 1)
        if control == "inject_v4l2_buf_flag_error":
            # OpenCV does not expose V4L2_BUF_FLAG_ERROR: it cannot be reported, only survived.
            got = [read(source) for _ in range(5)]
        else:
            got = read_until(
                source,
                lambda b=before: loop.status.reconnects > b.reconnects,
                hil_timing,
                f"a reconnect after {control}",
            )
        after = loop.status
        record_property(
            control,
            f"failures +{after.failures - before.failures}, reconnects "
            f"+{after.reconnects - before.reconnects}, missed +{after.missed - before.missed}, "
            f"last error {after.last_error!r}",
        )
        run = [frames[-1], *got]
        assert_never_frozen(run)
        for prev, cur in itertools.pairwise(run):
            assert not np.array_equal(prev.left, cur.left), f"a repeated image after {control}"
        if control != "inject_v4l2_buf_flag_error":
            assert after.failures > before.failures and after.last_error is not None
            gap_ns = max(b.stamp_ns - a.stamp_ns for a, b in itertools.pairwise(run))
            assert gap_ns > 3 * period_ns, f"no gap in the stamps after {control}"
        frames.extend(got)

    # No buffers at all: after give_up_s downstream gets a CaptureError, then frames resume.
    vivid_device.set_control("percentage_of_dropped_buffers", 100)
    try:
        with pytest.raises(CaptureError, match="no frame for"):
            for _ in range(1000):
                frames.append(read(source))
    finally:
        vivid_device.set_control("percentage_of_dropped_buffers", 0)
    # Each read during the outage raises again after a short wait; a caller retries.
    deadline = time.monotonic() + hil_timing.timeout(10)
    resumed = None
    while resumed is None:
        assert time.monotonic() < deadline, "no frame after the drops stopped"
        with contextlib.suppress(CaptureError):
            resumed = read(source)
    assert resumed.stamp_ns - frames[-1].stamp_ns > hil_timing.timeout(1.0) * 1e9 * 0.5
    assert_never_frozen([frames[-1], resumed])
