"""The localization loop: camera frames → every map localizer → the control loop.

One :meth:`LocalizationLoop.step` reads a frame, puts its stamp on the stack clock
(:class:`FramePacer`: a replayed source is paced to its recorded rate), runs the front end and
every map localizer (:class:`FrameLocalizer`: in this process, or in a worker process,
:mod:`robotstack.runtime.worker`), runs the selector step over the estimates where they arrive
(:meth:`~robotstack.runtime.navigator.Navigator.select`, with the odometry the control loop
publishes), hands the step to the control loop through a :class:`FrameHandoff` (its ``put``
never blocks), which takes its map→odom correction, and queues the image for recording. A
failing localization or selection step ends the camera side as failed: the control loop then
commands zero and ends the run.

:meth:`LocalizationLoop.run` repeats steps in the camera thread; the demo calls :meth:`step`
itself on a manual clock. A :class:`PipelinedLocalizer` (the worker processes) takes the next
frame before the estimates of the last one are back: :meth:`LocalizationLoop.run` then starts a
collector thread that runs the selector step and the hand-over of each frame as soon as its
estimates arrive, while the camera thread reads and submits; a :meth:`step` called alone hands
over the oldest frame in flight once ``depth`` frames are (and the rest when the source ends).
"""

from __future__ import annotations

import collections
import enum
import queue
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from robotstack.clock import NS_PER_S, Clock
from robotstack.estimate import PoseEstimate
from robotstack.runtime.navigator import LocalizationStep, Navigator
from robotstack.runtime.recorder import Recorder
from robotstack.runtime.records import ImageRecord
from robotstack.stereo import StereoFrame, StereoSource

#: A replayed frame this far (ns) behind its time when read is dropped: localization slower
#: than the recording skips frames instead of falling ever further behind.
REPLAY_MAX_LAG_NS = 100_000_000
#: Window (ns) over which the localization rate is measured.
RATE_WINDOW_NS = 2 * NS_PER_S
#: Localized frames that may wait for the control loop's selector step; the camera thread skips
#: a frame beyond it (localization faster than the control rate gains nothing).
MAX_PENDING_FRAMES = 2
#: Frames whose localization latency is kept for the summary (2 h at 15 Hz).
LATENCY_KEPT = 108_000
#: How often (s) the pipelined loop's threads look at the halt and the end of the reading.
COLLECT_POLL_S = 0.05


class CameraState(enum.StrEnum):
    """The camera thread's state."""

    STARTING = "starting"
    RUNNING = "running"
    ENDED = "ended"  # the source returned no more frames
    FAILED = "failed"  # the source raised


@dataclass(frozen=True)
class CameraStatus:
    """The camera thread's state and, when it failed, why (replaced whole, never mutated)."""

    state: CameraState
    error: str | None = None

    @property
    def stopped(self) -> str | None:
        """Why the camera has stopped for good (ended or failed), or ``None``."""
        if self.state in (CameraState.ENDED, CameraState.FAILED):
            return self.error or "camera stream ended"
        return None


@dataclass(frozen=True)
class LocalizedFrame:
    """What the camera thread hands to the control loop: the frame (stamp ``stamp_ns`` on the
    stack clock) and its localization step (every map localizer's estimate, the selection)."""

    stamp_ns: int
    frame: StereoFrame
    step: LocalizationStep


class FrameLocalizer(Protocol):
    """Runs the front end and the map localizers on one frame (in or out of process)."""

    def localize(self, stamp_ns: int, frame: StereoFrame) -> Mapping[str, PoseEstimate]:
        """Every map localizer's estimate for ``frame`` stamped ``stamp_ns`` (stack clock)."""
        ...

    def close(self) -> None:
        """Release workers (nothing for in-process localization)."""
        ...


@runtime_checkable
class PipelinedLocalizer(FrameLocalizer, Protocol):
    """A :class:`FrameLocalizer` that takes up to :attr:`depth` frames before the estimates of
    the first come back (:class:`~robotstack.runtime.worker.ProcessLocalizer`)."""

    depth: int

    @property
    def in_flight(self) -> int:
        """Frames submitted whose estimates have not been collected."""
        ...

    def submit(self, stamp_ns: int, frame: StereoFrame) -> None:
        """Start localizing ``frame`` (at most :attr:`depth` in flight)."""
        ...

    def collect(self) -> tuple[int, Mapping[str, PoseEstimate]]:
        """Wait for the oldest frame in flight: its stamp and every map localizer's estimate."""
        ...


class InProcessLocalizer:
    """Localization in the camera thread of this process (shares the GIL with control)."""

    def __init__(self, navigator: Navigator) -> None:
        self._navigator = navigator

    def localize(self, stamp_ns: int, frame: StereoFrame) -> Mapping[str, PoseEstimate]:
        return self._navigator.localize(stamp_ns, frame)

    def close(self) -> None:
        """Nothing to release."""


class FramePacer:
    """Puts frame stamps on the stack clock. A live source (``replay=False``) stamps on the stack
    clock already (its driver maps at the boundary): stamps are kept. A recording
    (``replay=True``: ``video``, ``kitti``, ``dataset``) has its own time base: every stamp is
    shifted by the first frame's offset to the clock, so it replays at its recorded rate
    (:meth:`place` then returns stamps ahead of now; the caller waits for them, and drops those
    more than :data:`REPLAY_MAX_LAG_NS` behind)."""

    def __init__(self, *, replay: bool) -> None:
        self.replay = replay
        self.offset_ns: int | None = None if replay else 0

    def place(self, stamp_ns: int, now_ns: int) -> int:
        """The stack-clock stamp (ns) of a frame stamped ``stamp_ns`` by its source."""
        if self.offset_ns is None:
            self.offset_ns = now_ns - stamp_ns
        return stamp_ns + self.offset_ns


class FrameHandoff:
    """What the camera side tells the control side, without a lock: localized frames (a
    :class:`queue.SimpleQueue`, at most :data:`MAX_PENDING_FRAMES` waiting) and the camera's
    :attr:`status`. Each counter and the status are written by one side only."""

    def __init__(self) -> None:
        self._frames: queue.SimpleQueue[LocalizedFrame] = queue.SimpleQueue()
        self._handed = 0  # camera side
        self._taken = 0  # control side
        self.status = CameraStatus(CameraState.STARTING)  # camera side

    @property
    def full(self) -> bool:
        """True while :data:`MAX_PENDING_FRAMES` frames wait for the control loop."""
        return self._handed - self._taken >= MAX_PENDING_FRAMES

    def put(self, localized: LocalizedFrame) -> None:
        """Hand a localized frame over (camera side; never blocks)."""
        self._handed += 1
        self._frames.put(localized)

    def take(self) -> LocalizedFrame | None:
        """The oldest frame waiting, or ``None`` (control side; never blocks)."""
        try:
            localized = self._frames.get_nowait()
        except queue.Empty:
            return None
        self._taken += 1
        return localized


class LocalizationLoop:
    """The camera side; see the module docstring. Keyword-only: ``source`` (stereo frames),
    ``localizer``, ``select`` (the selector step over a frame's estimates:
    :meth:`~robotstack.runtime.navigator.Navigator.select`), ``clock`` (stack clock),
    ``handoff`` (to the control loop), ``recording`` (images, optional), ``replay`` (the source
    is a recording: see :class:`FramePacer`)."""

    def __init__(
        self,
        *,
        source: StereoSource,
        localizer: FrameLocalizer,
        select: Callable[[int, Mapping[str, PoseEstimate]], LocalizationStep],
        clock: Clock,
        handoff: FrameHandoff,
        recording: Recorder | None = None,
        replay: bool = False,
    ) -> None:
        self.source = source
        self.localizer = localizer
        self.select = select
        self.clock = clock
        self.handoff = handoff
        self.recording = recording
        self.pacer = FramePacer(replay=replay)
        self.frames_read = 0
        self.frames_localized = 0
        self.frames_skipped = 0  # behind a replay, a repeated stamp, or the control loop
        #: Frame stamp to estimates handed over (ns), per localized frame.
        self.latency_ns: collections.deque[int] = collections.deque(maxlen=LATENCY_KEPT)
        self._last_stamp_ns: int | None = None
        self._done_stamps: collections.deque[int] = collections.deque()
        self._pending: queue.SimpleQueue[StereoFrame] = queue.SimpleQueue()  # in flight
        self._collector: threading.Thread | None = None
        self._status_lock = threading.Lock()  # camera side only: the control loop never takes it
        self.frames_submitted = 0

    @property
    def camera(self) -> CameraStatus:
        """The camera's state (and why it failed)."""
        return self.handoff.status

    def step(self, halt: threading.Event | None = None) -> LocalizedFrame | None:
        """Read one frame, localize it in every map, run its selector step and hand it to the
        control loop; ``None`` when no frame was handed over (the source ended or failed, the
        frame was skipped, localization or selection failed, or ``halt`` was set while a
        replayed frame waited for its time)."""
        try:
            frame = self.source.read()
        except Exception as exc:  # isolation: a failing camera must stop the chair, not hang it
            self._failed("camera failed", exc)
            return None
        if frame is None:
            localized = None
            localizer = self.localizer
            if isinstance(localizer, PipelinedLocalizer) and self._collector is None:
                localized = self._collect(localizer, keep=0)  # the frames still in flight
            self._set_status(CameraStatus(CameraState.ENDED))
            return localized
        self.frames_read += 1
        if self.camera.state is CameraState.STARTING:
            self._set_status(CameraStatus(CameraState.RUNNING))
        now_ns = self.clock.now_ns()
        stamp_ns = self.pacer.place(frame.stamp_ns, now_ns)
        if self.pacer.replay and now_ns - stamp_ns > REPLAY_MAX_LAG_NS:
            self.frames_skipped += 1  # behind the recording: drop it, as a camera's buffer would
            return None
        if stamp_ns > now_ns and halt is not None and halt.wait((stamp_ns - now_ns) / NS_PER_S):
            return None
        if self._last_stamp_ns is not None and stamp_ns <= self._last_stamp_ns:
            self.frames_skipped += 1  # a repeated stamp: the selector needs increasing ones
            return None
        if self.handoff.full:
            self.frames_skipped += 1  # the control loop has not taken the last ones yet
            return None
        localizer = self.localizer
        if not isinstance(localizer, PipelinedLocalizer):
            try:
                estimates = localizer.localize(stamp_ns, frame)
            except Exception as exc:  # isolation: a failing localization worker stops the chair
                self._failed("localization failed", exc)
                return None
            self._last_stamp_ns = stamp_ns
            return self._hand_over(stamp_ns, frame, estimates)
        try:
            localizer.submit(stamp_ns, frame)
        except Exception as exc:  # isolation: a failing localization worker stops the chair
            self._failed("localization failed", exc)
            return None
        self._last_stamp_ns = stamp_ns
        self.frames_submitted += 1
        self._pending.put(frame)
        if self._collector is not None:
            return None  # the collector thread hands it over
        return self._collect(localizer, keep=localizer.depth - 1)

    def _collect(self, localizer: PipelinedLocalizer, *, keep: int) -> LocalizedFrame | None:
        """Select and hand over the frames in flight beyond ``keep`` (oldest first); the last
        one handed over, or ``None``."""
        localized = None
        while localizer.in_flight > keep:
            frame = self._pending.get_nowait()
            try:
                stamp_ns, estimates = localizer.collect()
            except Exception as exc:  # isolation: a failing localization worker stops the chair
                self._failed("localization failed", exc)
                return None
            localized = self._hand_over(stamp_ns, frame, estimates)
            if localized is None:
                return None
        return localized

    def _hand_over(
        self, stamp_ns: int, frame: StereoFrame, estimates: Mapping[str, PoseEstimate]
    ) -> LocalizedFrame | None:
        """The selector step of a localized frame, handed to the control loop and recorded."""
        try:
            step = self.select(stamp_ns, estimates)
        except Exception as exc:  # isolation: a failing selection step stops the chair
            self._failed("localization step failed", exc)
            return None
        localized = LocalizedFrame(stamp_ns, frame, step)
        self.handoff.put(localized)
        done_ns = self.clock.now_ns()
        self.frames_localized += 1
        self.latency_ns.append(done_ns - stamp_ns)
        self._done_stamps.append(done_ns)
        while self._done_stamps and self._done_stamps[0] < done_ns - RATE_WINDOW_NS:
            self._done_stamps.popleft()
        if self.recording is not None:
            self.recording.record(ImageRecord(done_ns, frame))
        return localized

    def _failed(self, what: str, exc: Exception) -> None:
        """End the camera side with ``what`` and the exception as the reason (the control loop
        then commands zero and ends the run)."""
        self._set_status(CameraStatus(CameraState.FAILED, f"{what}: {type(exc).__name__}: {exc}"))

    def _set_status(self, status: CameraStatus) -> None:
        """Replace the camera's status, unless it has stopped already: the first reason (a
        failure, or the end of the stream) is kept (the camera and the collector thread both
        write it; the control loop only reads it)."""
        with self._status_lock:
            if self.handoff.status.stopped is None:
                self.handoff.status = status

    def rate_hz(self, now_ns: int) -> float:
        """Frames localized per second over the last :data:`RATE_WINDOW_NS` before ``now_ns``."""
        recent = [s for s in list(self._done_stamps) if s >= now_ns - RATE_WINDOW_NS]
        return len(recent) / (RATE_WINDOW_NS / NS_PER_S)

    def run(self, halt: threading.Event, stopping: Callable[[], bool]) -> None:
        """Steps until ``halt`` is set, ``stopping()`` is true or the camera stops. With a
        :class:`PipelinedLocalizer`, a collector thread (``nav-localized``, started here, so at
        this thread's scheduling policy) hands each frame over as soon as its estimates are
        back, while this thread reads and submits the next ones (at most ``depth`` in flight)."""
        localizer = self.localizer
        if isinstance(localizer, PipelinedLocalizer):
            self._run_pipelined(localizer, halt, stopping)
            return
        while not halt.is_set() and not stopping():
            self.step(halt)
            if self.camera.stopped is not None:
                return

    def _run_pipelined(
        self, localizer: PipelinedLocalizer, halt: threading.Event, stopping: Callable[[], bool]
    ) -> None:
        slots = threading.Semaphore(localizer.depth)  # released when a frame is collected
        reading = threading.Event()
        reading.set()
        collector = threading.Thread(
            target=self._collect_main,
            args=(localizer, slots, halt, reading),
            name="nav-localized",
            daemon=True,
        )
        self._collector = collector
        collector.start()
        try:
            while not halt.is_set() and not stopping() and self.camera.stopped is None:
                if not slots.acquire(timeout=COLLECT_POLL_S):
                    continue
                submitted = self.frames_submitted
                self.step(halt)
                if self.frames_submitted == submitted:
                    slots.release()  # nothing submitted
        finally:
            reading.clear()
            collector.join()

    def _collect_main(
        self,
        localizer: PipelinedLocalizer,
        slots: threading.Semaphore,
        halt: threading.Event,
        reading: threading.Event,
    ) -> None:
        """The collector thread: each frame in flight, oldest first, selected and handed over;
        ends when the reading has ended and nothing is in flight, or at ``halt``."""
        while not halt.is_set():
            try:
                frame = self._pending.get(timeout=COLLECT_POLL_S)
            except queue.Empty:
                if not reading.is_set():
                    return
                continue
            try:
                stamp_ns, estimates = localizer.collect()
            except Exception as exc:  # isolation: a failing localization worker stops the chair
                self._failed("localization failed", exc)
                return
            finally:
                slots.release()
            if self._hand_over(stamp_ns, frame, estimates) is None:
                return
