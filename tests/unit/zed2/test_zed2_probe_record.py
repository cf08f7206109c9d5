"""probe and record on a fake camera, run by the real capture thread on a manual clock."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest
from zed2_fakes import FakeCamera, FakeCapture

from robotstack.cli.zed2 import probe_loop
from robotstack.clock import ManualClock
from robotstack.datasets.video import Recorder, VideoFileSource, read_sidecar
from robotstack.drivers.zed2.capture import CaptureLoop, CaptureSettings, CaptureThread
from robotstack.drivers.zed2.modes import MODES
from robotstack.drivers.zed2.pipeline import decoder_for
from robotstack.drivers.zed2.record import record_live
from robotstack.drivers.zed2.zed_conf import ZedFactoryCalibration

VGA = MODES["VGA"]


class ConsumerPaced:
    """Wraps a fake camera so each grab waits until the previous frame was taken: every frame
    is delivered whatever the machine's load, so counts are exact."""

    def __init__(self, camera: FakeCamera) -> None:
        self.camera = camera
        self.loop: CaptureLoop | None = None
        self._tick = threading.Event()

    def factory(self) -> FakeCapture:
        capture = self.camera.factory()
        grab = capture.grab

        def paced_grab() -> bool:
            for _ in range(2000):
                status = self.loop.status if self.loop else None
                if status is None or status.captured == status.delivered:
                    break
                self._tick.wait(0.0005)
            return grab()

        capture.grab = paced_grab  # type: ignore[method-assign]
        return capture


@pytest.fixture
def camera() -> FakeCamera:
    image = np.random.default_rng(9).integers(0, 256, (VGA.height, VGA.width), dtype=np.uint8)
    return FakeCamera(ManualClock(10**9), image, fps=30)


def test_probe_measures_rate_and_reports_the_accepted_format(camera: FakeCamera) -> None:
    paced = ConsumerPaced(camera)
    paced.loop = CaptureLoop(
        paced.factory, CaptureSettings(VGA.width, VGA.height, 30), clock=camera.clock
    )
    result = probe_loop(paced.loop, VGA, seconds=1.0, clock=camera.clock)
    assert result.mode == "VGA" and result.fps == 30
    assert result.accepted == "1344x376@30 YUYV"
    assert result.error is None
    assert result.frames >= 29
    assert result.measured_fps == pytest.approx(30.0, rel=0.01)
    assert result.dropped == 0 and result.missed == 0 and result.fallback_stamps == 0


def test_record_live_writes_frames_and_stamps(
    tmp_path: Path, camera: FakeCamera, conf_path: Path
) -> None:
    paced = ConsumerPaced(camera)
    loop = CaptureLoop(paced.factory, CaptureSettings(VGA.width, VGA.height, 30),
                       clock=camera.clock, source="fake")  # fmt: skip
    paced.loop = loop
    out = tmp_path / "live.mkv"
    recorder = Recorder(out, (VGA.width, VGA.height), 30)
    thread = CaptureThread(loop)
    thread.start()
    try:
        record_live(loop, recorder, clock=camera.clock, max_frames=5)
    finally:
        thread.stop()
        recorder.close()
    rows = read_sidecar(tmp_path / "live.stamps.csv")
    assert len(rows) == 5
    assert all(r.original_stamp_ns is not None for r in rows)
    assert np.all(np.diff([r.stamp_ns for r in rows]) > 0)
    rectifier = ZedFactoryCalibration(conf_path).rectifier
    source = VideoFileSource(out, decoder_for(rectifier))
    frame = source.read()
    assert frame is not None and frame.stamp_ns == rows[0].stamp_ns
    left, _ = rectifier(VGA.eye_size).rectify(camera.image[:, :672], camera.image[:, 672:])
    np.testing.assert_array_equal(frame.left, left)
    source.close()
