"""The live camera as a :class:`~robotstack.stereo.StereoSource`."""

from __future__ import annotations

from collections.abc import Callable

from robotstack.clock import Clock, ns_to_seconds, seconds_to_ns
from robotstack.drivers.zed2.capture import CaptureError, CaptureLoop, CaptureThread, RawFrame
from robotstack.drivers.zed2.pipeline import RectifierFor, StereoDecoder
from robotstack.stereo import StereoCalibration, StereoFrame


class LiveStereoSource:
    """Rectified frames from a :class:`CaptureLoop`.

    ``read`` returns only frames newer than the last one returned; while the camera fails it
    keeps waiting (the loop re-opens with back-off in the background) and raises
    :class:`CaptureError` once it has handed out no frame for ``give_up_after_s`` (s, on
    ``clock``): the camera failing, or every frame arriving older than the loop's staleness limit.
    Callers that catch it may read again: the loop keeps retrying until :meth:`close`.
    With ``synchronous_wait`` nothing runs in the background: ``read`` steps the loop itself and
    calls ``synchronous_wait(delay_s)`` for each back-off (tests pass a manual clock's
    ``advance_s``).
    """

    def __init__(
        self,
        loop: CaptureLoop,
        rectifier_for: RectifierFor,
        *,
        clock: Clock,
        color: bool = False,
        give_up_after_s: float = 5.0,
        poll_s: float = 0.05,
        synchronous_wait: Callable[[float], object] | None = None,
    ) -> None:
        self.loop = loop
        settings = loop.settings
        rectifier = rectifier_for((settings.width // 2, settings.height))
        self._decoder = StereoDecoder(settings.width, settings.height, rectifier, color=color)
        self._clock = clock
        self._give_up_after_ns = seconds_to_ns(give_up_after_s)
        self._poll_s = poll_s
        self._last_progress_ns = clock.now_ns()
        self._thread: CaptureThread | None = None
        self._synchronous_wait = synchronous_wait
        if synchronous_wait is None:
            self._thread = CaptureThread(loop)
            self._thread.start()

    @property
    def calibration(self) -> StereoCalibration:
        """Rectified intrinsics of the mode being captured."""
        return self._decoder.rectifier.calibration

    def _frame(self, raw: RawFrame) -> StereoFrame:
        self._last_progress_ns = self._clock.now_ns()
        pair = self._decoder(raw.buffer)
        return StereoFrame(
            stamp_ns=raw.stamp_ns,
            left=pair.left,
            right=pair.right,
            calibration=self.calibration,
            sequence=raw.sequence,
            original_stamp_ns=raw.original_stamp_ns,
            color_left=pair.color_left,
        )

    def _check_alive(self) -> None:
        silent_ns = self._clock.now_ns() - self._last_progress_ns
        if silent_ns > self._give_up_after_ns:
            status = self.loop.status
            if status.failing_since_ns is not None or status.captured == 0:
                reason = status.last_error or "no frames"
            else:
                reason = f"{status.stale} frames discarded as older than stale_s"
            raise CaptureError(
                f"no frame for {ns_to_seconds(silent_ns):.1f} s ({reason}; "
                f"{status.failures} failures, retrying)"
            )

    def read(self) -> StereoFrame | None:
        """The next new frame; ``None`` once closed. Raises :class:`CaptureError` on a
        persistent failure (each call during an outage waits at least ``poll_s`` first, so a
        caller that retries does not spin)."""
        while True:
            raw = self.loop.take()
            if raw is not None:
                return self._frame(raw)
            if self.loop.closed:
                return None
            if self._synchronous_wait is not None:
                delay_s = self.loop.step()
                raw = self.loop.take()
                if raw is not None:
                    return self._frame(raw)
                self._check_alive()
                if delay_s > 0:
                    self._synchronous_wait(delay_s)
                continue
            raw = self.loop.wait_frame(self._poll_s)
            if raw is not None:
                return self._frame(raw)
            self._check_alive()

    def close(self) -> None:
        """Stop capturing and release the device. Safe to call twice."""
        if self._thread is not None:
            self._thread.stop()
        self.loop.close()
