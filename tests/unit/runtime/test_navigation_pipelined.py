"""Two frames in flight in the localization worker: each frame's estimates come back in order,
from its own images (the shared-memory block of a frame is reused only after its estimates were
collected), the transfer and per-stage CPU are reported, and the camera loop hands every frame
over at its own stamp, draining the frames in flight when the stream ends."""

from __future__ import annotations

import queue
import threading
from pathlib import Path

import numpy as np
import pytest
from navigation_scripted import (
    CALIBRATION,
    PLUGIN_MODULES,
    WORLD,
    build,
    load,
    run,
    write_config,
)
from navigation_scripted import manager as scripted_manager

from robotstack.clock import ManualClock, MonotonicClock
from robotstack.estimate import PoseEstimate
from robotstack.geometry import Pose2D
from robotstack.localizer_contract import STEREO_FRAME
from robotstack.runtime import assembly, worker
from robotstack.runtime.localization_loop import CameraState, FrameHandoff, LocalizationLoop
from robotstack.runtime.navigator import LocalizationStep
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


class HeldLocalizer:
    """An in-process :class:`PipelinedLocalizer`: a frame's estimates (none: no maps) come
    back when the test releases them."""

    depth = 2

    def __init__(self) -> None:
        self.stamps: list[int] = []
        self.released = threading.Semaphore(0)
        self._waiting: queue.SimpleQueue[int] = queue.SimpleQueue()
        self._in_flight = 0

    @property
    def in_flight(self) -> int:
        return self._in_flight

    def submit(self, stamp_ns: int, frame: StereoFrame) -> None:
        assert self._in_flight < self.depth
        self._in_flight += 1
        self.stamps.append(stamp_ns)
        self._waiting.put(stamp_ns)

    def collect(self) -> tuple[int, dict[str, PoseEstimate]]:
        stamp = self._waiting.get(timeout=10)
        assert self.released.acquire(timeout=10)
        self._in_flight -= 1
        return stamp, {}

    def localize(self, stamp_ns: int, frame: StereoFrame) -> dict[str, PoseEstimate]:
        raise AssertionError("the pipelined loop submits")

    def close(self) -> None:
        pass


class GatedSource:
    """Frames stamped by a real clock, each read waiting for the test's permission."""

    calibration = CALIBRATION

    def __init__(self) -> None:
        self.gate = threading.Semaphore(0)
        self.closed = threading.Event()
        self.clock = MonotonicClock()
        self.sequence = 0

    def read(self) -> StereoFrame | None:
        while not self.gate.acquire(timeout=0.05):
            if self.closed.is_set():
                return None
        self.sequence += 1
        frame = _frame(0, self.sequence)
        return StereoFrame(self.clock.now_ns(), frame.left, frame.right, CALIBRATION, self.sequence)

    def close(self) -> None:
        self.closed.set()


def test_the_collector_hands_a_frame_over_while_the_camera_waits_for_the_next() -> None:
    source = GatedSource()
    localizer = HeldLocalizer()
    handoff = FrameHandoff()
    selected = threading.Event()

    def select(stamp_ns: int, estimates: object) -> LocalizationStep:
        selected.set()
        return LocalizationStep(stamp_ns, {}, None, None)  # type: ignore[arg-type]

    loop = LocalizationLoop(
        source=source, localizer=localizer, select=select, clock=MonotonicClock(), handoff=handoff
    )
    halt = threading.Event()
    camera = threading.Thread(target=loop.run, args=(halt, lambda: False))
    camera.start()
    try:
        source.gate.release()  # frame 1 is read and submitted; then the camera waits for frame 2
        localizer.released.release()  # frame 1's estimates are back
        assert selected.wait(10)
        taken = handoff.take()
        assert taken is not None and [taken.stamp_ns] == localizer.stamps  # frame 2 never read
        assert (loop.frames_read, loop.frames_localized) == (1, 1)
        source.gate.release()
        source.gate.release()  # frames 2 and 3 in flight: frame 4 waits for a free slot
        source.gate.release()
        for _ in range(3):
            localizer.released.release()
        source.close()
        camera.join(timeout=10)
        assert not camera.is_alive()
        assert loop.camera.state is CameraState.ENDED
        # every frame read was localized, or skipped because the control loop took none
        assert loop.frames_read == 4 and loop.frames_localized == len(localizer.stamps)
        assert loop.frames_localized + loop.frames_skipped == 4
    finally:
        halt.set()
        source.close()
        camera.join(timeout=10)


def test_a_lost_map_runs_after_the_estimates_and_is_lost_for_the_selector(tmp_path: Path) -> None:
    clock = ManualClock(1_000_000_000)
    cfg = load(tmp_path)
    pipeline = assembly.build_pipeline(cfg, clock, scripted_manager())
    WORLD.reset(Pose2D.identity)
    WORLD.lost = {"map2"}
    frame = _frame(0, 1)
    first = pipeline.process(100, {STEREO_FRAME: frame})
    assert first["map1"].ok and not first["map2"].ok
    lost = worker.lost_maps(pipeline)
    assert lost == ["map2"] and "map2" not in worker.tracking_first(pipeline, lost)
    WORLD.lost = set()  # map2 would relocalize on this frame, but only after the estimates
    derived = pipeline.derive({STEREO_FRAME: frame})
    sent = pipeline.localize(200, derived, names=worker.tracking_first(pipeline, lost))
    sent.update(worker.relocalizing(pipeline, lost, 200))
    assert sent["map1"].ok and set(sent) >= {"map1", "map2"}
    late = sent["map2"]
    assert not late.ok and late.pose is None and late.stamp_ns == 200
    assert late.error == "relocalizing after this frame's step (scripted loss)"
    after = pipeline.localize(200, derived, names=lost)  # the map runs after the estimates
    assert after["map2"].ok and worker.lost_maps(pipeline) == []  # tracks from the next frame


def test_a_lost_map_runs_after_the_estimates_only_while_no_newer_frame_waits(
    tmp_path: Path,
) -> None:
    clock = ManualClock(1_000_000_000)
    cfg = load(tmp_path)
    pipeline = assembly.build_pipeline(cfg, clock, scripted_manager())
    WORLD.reset(Pose2D.identity)
    WORLD.lost = {"map2"}
    frame = _frame(0, 1)
    pipeline.process(100, {STEREO_FRAME: frame})
    lost = worker.lost_maps(pipeline)
    assert lost == ["map2"]
    WORLD.lost = set()
    gate = worker.IdleGate(max_wait_ns=1_000)
    ran = worker.relocalize_when_idle(  # never ran in the gate: runs although a frame waits
        pipeline,
        200,
        pipeline.derive({STEREO_FRAME: frame}),
        lost,
        gate,
        newer_waiting=lambda: True,
    )
    assert ran["map2"].ok
    WORLD.lost = {"map2"}
    pipeline.process(300, {STEREO_FRAME: frame})
    WORLD.lost = set()
    derived = pipeline.derive({STEREO_FRAME: frame})
    held = worker.relocalize_when_idle(
        pipeline, 400, derived, lost, gate, newer_waiting=lambda: True
    )
    assert held == {} and worker.lost_maps(pipeline) == ["map2"] and gate.skipped == 1
    asked: list[bool] = []

    def idle() -> bool:
        asked.append(False)
        return False

    ran = worker.relocalize_when_idle(pipeline, 500, derived, lost, gate, newer_waiting=idle)
    assert ran["map2"].ok and asked == [False] and worker.lost_maps(pipeline) == []
