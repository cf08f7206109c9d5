"""Two frames in flight in the localization worker: each frame's estimates come back in order,
from its own images (the shared-memory block of a frame is reused only after its estimates were
collected), the transfer and per-stage CPU are reported, and the camera loop hands every frame
over at its own stamp, draining the frames in flight when the stream ends."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from navigation_scripted import CALIBRATION, PLUGIN_MODULES, build, load, run, write_config

from robotstack.clock import ManualClock
from robotstack.runtime.localization_loop import CameraState
from robotstack.runtime.robot_config import load_robot_config
from robotstack.runtime.worker import LocalizationWorkerError, ProcessLocalizer
from robotstack.stereo import StereoFrame


def _frame(value: int, sequence: int) -> StereoFrame:
    shape = (CALIBRATION.height, CALIBRATION.width)
    image = np.full(shape, value, np.uint8)
    return StereoFrame(1_000 + sequence, image, 255 - image, CALIBRATION, sequence)


def test_two_frames_in_flight_come_back_in_order_from_their_own_images(tmp_path: Path) -> None:
    path = write_config(tmp_path, maps=())
    path.write_text(path.read_text() + '[[localizer]]\nplugin = "image-echo"\nname = "echo"\n')
    localizer = ProcessLocalizer(load_robot_config(path, environ={}), plugin_modules=PLUGIN_MODULES)
    try:
        assert localizer.depth == 2
        localizer.submit(100, _frame(10, 0))
        localizer.submit(200, _frame(20, 1))
        with pytest.raises(LocalizationWorkerError, match="2 frames already in flight"):
            localizer.submit(300, _frame(30, 2))
        seen = []
        for stamp, value in ((300, 30), (400, 40), (500, 50)):
            got_stamp, estimates = localizer.collect()
            seen.append((got_stamp, estimates["echo"].pose.x))  # type: ignore[union-attr]
            localizer.submit(stamp, _frame(value, stamp))  # reuses the collected frame's block
        seen += [(s, e["echo"].pose.x) for s, e in (localizer.collect(), localizer.collect())]  # type: ignore[union-attr]
        assert seen == [(100, 10), (200, 20), (300, 30), (400, 40), (500, 50)]
        with pytest.raises(LocalizationWorkerError, match="no frame in flight"):
            localizer.collect()
        assert len(localizer.stats.transfer_cpu_ns) == 5
        assert localizer.stats.stage_cpu_ns["echo"] > 0
    finally:
        localizer.close()


def test_the_camera_loop_hands_every_frame_over_and_drains_at_the_end(tmp_path: Path) -> None:
    clock = ManualClock(1_000_000_000)
    cfg = load(tmp_path)
    runtime, source = build(cfg, clock)
    localizer = ProcessLocalizer(cfg, plugin_modules=PLUGIN_MODULES)
    runtime.localization.localizer = localizer
    try:
        run(runtime, clock, 30)  # six frames read
        loop = runtime.localization
        assert (loop.frames_read, loop.frames_localized, localizer.in_flight) == (6, 5, 1)
        source.ended = True
        last = loop.step()
        assert last is not None and loop.camera.state is CameraState.ENDED
        assert (loop.frames_localized, localizer.in_flight) == (6, 0)
        stamps = []
        while (taken := runtime.control.handoff.take()) is not None:
            stamps.append(taken.stamp_ns)
            assert taken.step.stamp_ns == taken.frame.stamp_ns == taken.stamp_ns
            assert all(e.stamp_ns == taken.stamp_ns for e in taken.step.estimates.values())
        assert stamps == sorted(stamps) and stamps[-1] == last.stamp_ns
    finally:
        runtime.close()
