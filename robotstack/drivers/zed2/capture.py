"""UVC capture through OpenCV's V4L2 backend, and the loop that keeps only the newest frame.

:class:`CaptureLoop` is a step function (open if needed, grab one frame, stamp it, keep it) so
tests drive it with a fake capture and a :class:`~robotstack.clock.ManualClock`;
:class:`CaptureThread` runs it on a thread against a real device. Frames are stamped with the
V4L2 buffer time (``CAP_PROP_POS_MSEC``, the kernel's monotonic clock) mapped into the stack clock
with a :class:`~robotstack.clock.StampMapper`, falling back to the grab time when the backend
gives no usable buffer time.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Protocol, cast

import cv2
import numpy as np
from numpy.typing import NDArray

from robotstack.clock import Clock, StampMapper, ns_to_seconds, seconds_to_ns
from robotstack.errors import RobotstackError

FOURCC_YUYV = "YUYV"


class CaptureError(RobotstackError):
    """The camera cannot be opened, delivers no frames, or accepted another mode than asked."""


class VideoCaptureLike(Protocol):
    """The part of ``cv2.VideoCapture`` the capture path uses (a fake implements it in tests)."""

    def isOpened(self) -> bool: ...
    def set(self, propId: int, value: float) -> bool: ...
    def get(self, propId: int) -> float: ...
    def grab(self) -> bool: ...
    def retrieve(self) -> tuple[bool, NDArray[np.uint8] | None]: ...
    def release(self) -> None: ...


CaptureFactory = Callable[[], VideoCaptureLike]


def v4l2_factory(device: str | int) -> CaptureFactory:
    """A factory opening ``device`` (a path like ``/dev/video0`` or an index) with V4L2."""

    def open_device() -> VideoCaptureLike:
        return cast(VideoCaptureLike, cv2.VideoCapture(device, cv2.CAP_V4L2))

    return open_device


@dataclass(frozen=True, slots=True)
class CaptureSettings:
    """What to ask the device for: side-by-side frame size (px), frame rate (Hz), pixel format,
    and the driver queue length (``None`` leaves it alone)."""

    width: int
    height: int
    fps: float
    fourcc: str | None = FOURCC_YUYV
    buffer_size: int | None = 2


@dataclass(frozen=True, slots=True)
class AcceptedFormat:
    """What the device accepted, read back after setting: size (px), rate (Hz), pixel format,
    and whether OpenCV converts to BGR."""

    width: int
    height: int
    fps: float
    fourcc: str
    convert_rgb: bool


def _fourcc_text(value: float) -> str:
    code = int(value)
    return "".join(chr((code >> (8 * i)) & 0xFF) for i in range(4)).strip("\x00")


def configure(capture: VideoCaptureLike, settings: CaptureSettings) -> AcceptedFormat:
    """Set pixel format, width (before height), height, then frame rate, raw buffers
    (``CAP_PROP_CONVERT_RGB`` off) and the queue length; return what the device accepted."""
    if settings.fourcc is not None:
        capture.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter.fourcc(*settings.fourcc))
    capture.set(cv2.CAP_PROP_FRAME_WIDTH, settings.width)
    capture.set(cv2.CAP_PROP_FRAME_HEIGHT, settings.height)
    capture.set(cv2.CAP_PROP_FPS, settings.fps)
    capture.set(cv2.CAP_PROP_CONVERT_RGB, 0)
    if settings.buffer_size is not None:
        capture.set(cv2.CAP_PROP_BUFFERSIZE, settings.buffer_size)
    return AcceptedFormat(
        width=int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)),
        height=int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)),
        fps=float(capture.get(cv2.CAP_PROP_FPS)),
        fourcc=_fourcc_text(capture.get(cv2.CAP_PROP_FOURCC)),
        convert_rgb=bool(capture.get(cv2.CAP_PROP_CONVERT_RGB)),
    )


@dataclass(frozen=True, slots=True)
class Backoff:
    """Retry delays after a failure: ``initial_s``, multiplied by ``factor`` per further failure,
    at most ``max_s``."""

    initial_s: float = 0.1
    factor: float = 2.0
    max_s: float = 2.0

    def delay_s(self, consecutive_failures: int) -> float:
        """Delay (s) after the ``consecutive_failures``-th failure in a row (1-based)."""
        return min(self.max_s, self.initial_s * self.factor ** max(consecutive_failures - 1, 0))


@dataclass(frozen=True, slots=True)
class RawFrame:
    """A captured side-by-side buffer: ``sequence`` (1-based, counts every captured frame),
    ``stamp_ns`` on the stack clock, ``original_stamp_ns`` in the V4L2 monotonic domain (``None``
    when the grab time was used) and the buffer as the backend returned it."""

    sequence: int
    stamp_ns: int
    original_stamp_ns: int | None
    buffer: NDArray[np.uint8]


@dataclass(frozen=True, slots=True)
class CaptureStatus:
    """Counters and state of a capture loop.

    ``captured``: frames grabbed; ``delivered``: frames handed out; ``dropped``: frames replaced
    by a newer one before anybody took them; ``stale``: frames discarded as too old when taken;
    ``missed``: frames the device skipped, inferred from gaps in its buffer stamps;
    ``fallback_stamps``: frames stamped with grab time; ``failures``: failed opens or reads;
    ``reconnects``: successful re-opens after a failure; ``failing_since_ns``: stack time of the
    first failure of the current outage (``None`` while healthy).
    """

    connected: bool = False
    accepted: AcceptedFormat | None = None
    captured: int = 0
    delivered: int = 0
    dropped: int = 0
    stale: int = 0
    missed: int = 0
    fallback_stamps: int = 0
    failures: int = 0
    reconnects: int = 0
    last_error: str | None = None
    failing_since_ns: int | None = None
    last_frame_ns: int | None = None


class CaptureLoop:
    """Open, grab, stamp, keep the newest: one :meth:`step` at a time.

    ``open_capture`` makes a fresh capture (called again after every failure, with back-off);
    ``stale_after_s`` discards a kept frame older than that when it is taken, so a frame left
    over from before a stall is never handed out as current.
    """

    def __init__(
        self,
        open_capture: CaptureFactory,
        settings: CaptureSettings,
        *,
        clock: Clock,
        backoff: Backoff | None = None,
        stale_after_s: float = 0.5,
        source: str = "camera",
    ) -> None:
        self._open_capture = open_capture
        self.settings = settings
        self._clock = clock
        self._backoff = backoff or Backoff()
        self._stale_after_ns = seconds_to_ns(stale_after_s)
        self.source = source
        self._capture: VideoCaptureLike | None = None
        self._mapper = StampMapper()
        self._retry_at_ns: int | None = None
        self._consecutive_failures = 0
        self._ever_connected = False
        self._last_original_ns: int | None = None
        self._last_stamp_ns: int | None = None
        self._slot: RawFrame | None = None
        self._slot_taken = True
        self._status = CaptureStatus()
        self._cond = threading.Condition()
        self._step_lock = threading.Lock()
        self._closed = False

    @property
    def status(self) -> CaptureStatus:
        """A snapshot of the counters."""
        with self._cond:
            return self._status

    def _update(self, **changes: object) -> None:
        self._status = replace(self._status, **changes)  # type: ignore[arg-type]

    def _fail(self, message: str, now_ns: int) -> float:
        if self._capture is not None:
            self._release()
        self._consecutive_failures += 1
        delay_s = self._backoff.delay_s(self._consecutive_failures)
        self._retry_at_ns = now_ns + seconds_to_ns(delay_s)
        with self._cond:
            self._update(
                connected=False,
                failures=self._status.failures + 1,
                last_error=f"{self.source}: {message}",
                failing_since_ns=self._status.failing_since_ns
                if self._status.failing_since_ns is not None
                else now_ns,
            )
            self._cond.notify_all()
        return delay_s

    def _release(self) -> None:
        capture, self._capture = self._capture, None
        if capture is not None:
            capture.release()

    def _open(self, now_ns: int) -> float | None:
        """Open and configure a capture; the back-off delay (s) on failure, else ``None``."""
        try:
            capture = self._open_capture()
        except (cv2.error, OSError, RobotstackError) as exc:
            return self._fail(f"cannot open: {exc}", now_ns)
        self._capture = capture
        if not capture.isOpened():
            return self._fail("cannot open (device absent or busy)", now_ns)
        try:
            accepted = configure(capture, self.settings)
        except cv2.error as exc:
            return self._fail(f"cannot configure: {exc}", now_ns)
        wanted = (self.settings.width, self.settings.height)
        if (accepted.width, accepted.height) != wanted:
            return self._fail(
                f"device accepted {accepted.width}x{accepted.height}, not the requested "
                f"{wanted[0]}x{wanted[1]}",
                now_ns,
            )
        with self._cond:
            self._update(
                connected=True,
                accepted=accepted,
                reconnects=self._status.reconnects + (1 if self._ever_connected else 0),
            )
        self._ever_connected = True
        return None

    def _stamp(self, pos_msec: float, grab_ns: int) -> tuple[int, int | None]:
        original: int | None = None
        if math.isfinite(pos_msec) and pos_msec > 0:
            candidate = round(pos_msec * 1_000_000)
            if self._last_original_ns is None or candidate > self._last_original_ns:
                original = candidate
        if original is None:
            stamp = grab_ns
        else:
            fps = self._status.accepted.fps if self._status.accepted else self.settings.fps
            if self._last_original_ns is not None and fps > 0:
                period_ns = 1e9 / fps
                gap = original - self._last_original_ns
                if gap > 1.5 * period_ns:
                    with self._cond:
                        self._update(missed=self._status.missed + round(gap / period_ns) - 1)
            self._last_original_ns = original
            stamp = self._mapper.map(original, grab_ns)
        if self._last_stamp_ns is not None and stamp <= self._last_stamp_ns:
            stamp = self._last_stamp_ns + 1
        self._last_stamp_ns = stamp
        return stamp, original

    def step(self) -> float:
        """One iteration: (re)open if needed and due, grab and keep one frame.

        Returns how long (s) to wait before the next step: 0 after a frame, the back-off delay
        after a failure or while one is pending.
        """
        with self._step_lock:
            try:
                if self._closed:
                    return self._backoff.max_s
                return self._step()
            finally:
                if self._closed:
                    self._release()

    def report_failure(self, message: str) -> float:
        """Count a failure found outside the loop (e.g. an unexpected exception on the capture
        thread): the capture is released and re-opened after the back-off delay (s, returned)."""
        with self._step_lock:
            return self._fail(message, self._clock.now_ns())

    def _step(self) -> float:
        now_ns = self._clock.now_ns()
        if self._capture is None:
            if self._retry_at_ns is not None and now_ns < self._retry_at_ns:
                return ns_to_seconds(self._retry_at_ns - now_ns)
            delay_s = self._open(now_ns)
            if delay_s is not None:
                return delay_s
        assert self._capture is not None
        try:
            grabbed = self._capture.grab()
            grab_ns = self._clock.now_ns()
            pos_msec = self._capture.get(cv2.CAP_PROP_POS_MSEC) if grabbed else math.nan
            ok, buffer = self._capture.retrieve() if grabbed else (False, None)
        except cv2.error as exc:
            return self._fail(f"read failed: {exc}", self._clock.now_ns())
        if not grabbed:
            return self._fail("grab failed (unplugged?)", grab_ns)
        if not ok or buffer is None:
            return self._fail("retrieve failed", grab_ns)
        stamp_ns, original_ns = self._stamp(pos_msec, grab_ns)
        self._consecutive_failures = 0
        self._retry_at_ns = None
        with self._cond:
            sequence = self._status.captured + 1
            self._update(
                captured=sequence,
                dropped=self._status.dropped + (0 if self._slot_taken else 1),
                fallback_stamps=self._status.fallback_stamps + (original_ns is None),
                failing_since_ns=None,
                last_frame_ns=stamp_ns,
            )
            self._slot = RawFrame(sequence, stamp_ns, original_ns, buffer)
            self._slot_taken = False
            self._cond.notify_all()
        return 0.0

    def _take_locked(self) -> RawFrame | None:
        if self._slot is None or self._slot_taken:
            return None
        frame = self._slot
        self._slot_taken = True
        if self._clock.now_ns() - frame.stamp_ns > self._stale_after_ns:
            self._update(stale=self._status.stale + 1)
            return None
        self._update(delivered=self._status.delivered + 1)
        return frame

    def take(self) -> RawFrame | None:
        """The newest frame not handed out before, or ``None`` (no new frame, or too old)."""
        with self._cond:
            return self._take_locked()

    def wait_frame(self, timeout_s: float) -> RawFrame | None:
        """Like :meth:`take`, waiting up to ``timeout_s`` (real time) for a new frame."""
        with self._cond:
            frame = self._take_locked()
            if frame is None and not self._closed:
                self._cond.wait(timeout_s)
                frame = self._take_locked()
            return frame

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._closed

    def close(self) -> None:
        """Release the device (now, or at the end of a step in progress on another thread);
        further steps do nothing. Safe to call twice."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        if self._step_lock.acquire(blocking=False):
            try:
                self._release()
            finally:
                self._step_lock.release()


class CaptureThread:
    """Runs a :class:`CaptureLoop` on a daemon thread until stopped."""

    def __init__(self, loop: CaptureLoop) -> None:
        self.loop = loop
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=self._run, name=f"capture {loop.source}", daemon=True
        )

    def start(self) -> None:
        """Start stepping."""
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set() and not self.loop.closed:
            try:
                wait_s = self.loop.step()
            except Exception as exc:  # isolation: a broken backend must not kill capture silently
                wait_s = self.loop.report_failure(f"unexpected {type(exc).__name__}: {exc}")
            if wait_s > 0:
                self._stop.wait(wait_s)

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the thread, then close the loop (the device is released by the loop)."""
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout_s)
        self.loop.close()
