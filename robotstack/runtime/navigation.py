"""The navigation runtime: the threads around the pure :class:`Navigator`, and their lifecycle.

- **Control thread** (``control.rate_hz``, SCHED_FIFO when asked):
  :class:`~robotstack.runtime.control_loop.ControlLoop` — each cycle steps the simulator peer
  when there is one, polls the drive's feedback into wheel odometry, takes the map→odom
  correction of every selector step the camera thread has handed over since the last cycle,
  asks the navigator for this cycle's command and ticks the driver (supervisor, smoother, CAN
  frame). It owns the navigator's odometry and correction and never waits for the camera or
  the recorder.
- **Camera thread**: :class:`~robotstack.runtime.localization_loop.LocalizationLoop` — reads the
  stereo source, paces a replayed one, runs the front end and every map localizer (in this
  process, or in a worker process: :mod:`robotstack.runtime.worker`), then the selector step
  over their estimates (with the odometry the control thread publishes), and hands the step to
  the control thread through a queue whose ``put`` never blocks.
- **Recording thread**: :class:`~robotstack.runtime.recording_queue.RecordingQueue` — every
  record (the raw CAN frames too, from the driver's frame listener) goes on a bounded queue that
  this thread drains into the recorder; a record beyond the bound is dropped and counted per
  channel (status line and summary).

What the status line and the summary show is computed by :mod:`robotstack.runtime.run_status`.
Stops, each stated in the status: no valid map / stale pose / stale odometry (the navigator
commands zero in the next control cycle); the camera stream ended or failed, or a selection step
failed (zero at once, then the run ends); a CAN or drive fault (the driver's supervisor stops and
latches); goal reached; :meth:`NavigationRuntime.request_stop` (SIGINT/SIGTERM in the CLI): fast
ramp to zero, disable frames, bus closed.

Tests and the demo step :attr:`NavigationRuntime.control` and :attr:`NavigationRuntime.localization`
directly on a :class:`~robotstack.clock.ManualClock`; :meth:`NavigationRuntime.start` runs the
threads on a real clock. :func:`robotstack.runtime.assembly.build_runtime` builds a runtime from a
robot description.
"""

from __future__ import annotations

import gc
import os
import threading
from collections.abc import Callable
from typing import TYPE_CHECKING

from robotstack.clock import NS_PER_S, Clock
from robotstack.drivers.joyunit.realtime import set_fifo_priority
from robotstack.errors import ConfigError
from robotstack.runtime import run_status
from robotstack.runtime.control_loop import SHUTDOWN_WAIT_NS, ControlLoop, StopRequest
from robotstack.runtime.imu_feed import ImuFeed
from robotstack.runtime.localization_loop import (
    CameraState,
    FrameHandoff,
    FrameLocalizer,
    InProcessLocalizer,
    LocalizationLoop,
)
from robotstack.runtime.navigator import Navigator
from robotstack.runtime.recorder import Recorder, can_frame_listener
from robotstack.runtime.recording_queue import RecordingQueue
from robotstack.runtime.run_status import RunSummary, StatusSnapshot
from robotstack.stereo import StereoSource

if TYPE_CHECKING:
    from robotstack.runtime.assembly import Drive


class NavigationRuntime:
    """The running robot; see the module docstring.

    Keyword-only: ``navigator``, ``drive`` (driver and optional simulator peer), ``source``
    (stereo frames), ``clock`` (stack clock), ``period_ns`` (control period), ``recorder``
    (MCAP / live view, optional; it also gets every raw CAN frame of the drive), ``localizer``
    (default: in this process), ``replay`` (the source is a recording: see
    :class:`~robotstack.runtime.localization_loop.FramePacer`), ``realtime_priority``
    (SCHED_FIFO 1-99 for the control thread, optional; then the camera thread runs one below
    it, the thread in :meth:`run` and the recording thread two below, a localization worker
    built by :func:`~robotstack.runtime.assembly.build_runtime` three below: no thread that
    holds the GIL is preempted by the machine's other work while the control loop waits for it),
    ``imu`` (optional: the control loop polls it; its state is in the status and the summary).
    """

    def __init__(
        self,
        *,
        navigator: Navigator,
        drive: Drive,
        source: StereoSource,
        clock: Clock,
        period_ns: int,
        recorder: Recorder | None = None,
        localizer: FrameLocalizer | None = None,
        realtime_priority: int | None = None,
        replay: bool = False,
        imu: ImuFeed | None = None,
    ) -> None:
        if realtime_priority is not None and not 1 <= realtime_priority <= 99:
            raise ConfigError(
                f"must be in [1, 99], got {realtime_priority}", field="realtime_priority"
            )
        self.navigator = navigator
        self.drive = drive
        self.clock = clock
        self.realtime_priority = realtime_priority
        self.recording = RecordingQueue(recorder) if recorder is not None else None
        if self.recording is not None:  # raw CAN frames, both directions: enqueued only
            drive.driver.add_frame_listener(can_frame_listener(self.recording, clock))
        handoff = FrameHandoff()
        self.stop = StopRequest(drive, clock)
        self.control = ControlLoop(
            navigator=navigator,
            drive=drive,
            clock=clock,
            period_ns=period_ns,
            handoff=handoff,
            stop=self.stop,
            recording=self.recording,
            imu=imu,
        )
        self.imu = imu
        self.localization = LocalizationLoop(
            source=source,
            localizer=localizer or InProcessLocalizer(navigator),
            select=navigator.select,
            clock=clock,
            handoff=handoff,
            recording=self.recording,
            replay=replay,
        )
        self.control_error: str | None = None  # the control thread ended with an exception
        self._halt = threading.Event()  # ends the loops at once (after the shutdown ramp)
        self._finished = threading.Event()  # the control loop has ended
        self._threads: list[threading.Thread] = []
        self._start_error: BaseException | None = None
        self._started = threading.Event()
        self._closed = False

    @property
    def stop_reason(self) -> str | None:
        """Why the run is stopping (``None`` until a stop was requested)."""
        return self.stop.reason

    # -- status ----------------------------------------------------------------------------

    def status(self) -> StatusSnapshot:
        """A snapshot for the status line (safe from any thread)."""
        now_ns = self.clock.now_ns()
        control = self.control
        last = control.last_cycle
        follower = self.navigator.follower
        camera = self.localization.camera
        return run_status.status_snapshot(
            now_ns=now_ns,
            last_cycle=last,
            state=control.state_text(last[0]) if last is not None else "",
            reason=control.reason(last[0]) if last is not None else "",
            step=self.navigator.last_step,
            localization_hz=self.localization.rate_hz(now_ns),
            frames=self.navigator.stats.frames,
            fault=self.drive.driver.fault,
            camera=camera.error or camera.state.value,
            cycles=control.cycles,
            late_max_ns=control.late_max_ns,
            progress_m=follower.progress_m,
            length_m=follower.line.length_m,
            reset=control.last_reset,
            recording_drops=self.recording.drops() if self.recording is not None else {},
            imu=self.imu.state(now_ns) if self.imu is not None else "off",
        )

    def summary(self) -> RunSummary:
        """The run's summary so far."""
        camera = self.localization.camera
        recording = self.recording
        return run_status.run_summary(
            stop_reason=self.stop.reason,
            cycles=self.control.cycles,
            stats=self.navigator.stats,
            trips=[trip.reason for trip in self.drive.supervisor.trips],
            control_error=self.control_error,
            camera=camera.error or camera.state.value,
            camera_failed=camera.state is CameraState.FAILED,
            lateness_ns=self.control.lateness_ns,
            latency_ns=self.localization.latency_ns,
            frames_skipped=self.localization.frames_skipped,
            recording_drops=recording.drops() if recording is not None else {},
            recording_error=recording.error if recording is not None else None,
            imu=self.imu.state(self.clock.now_ns()) if self.imu is not None else "off",
        )

    # -- threads ---------------------------------------------------------------------------

    def start(self) -> None:
        """Start the control, recording and camera threads (raises if the control thread
        cannot get its real-time priority)."""
        if self._threads:
            return
        gc.freeze()  # the maps and models built so far never become garbage: skip them in GC
        if self.recording is not None:
            # before the control thread records anything (until then records are written by
            # their caller); it inherits this thread's policy (in run(): two below control)
            self.recording.start()
        control = threading.Thread(target=self._control_main, name="nav-control", daemon=True)
        camera = threading.Thread(target=self._camera_main, name="nav-camera", daemon=True)
        self._threads = [control, camera]
        control.start()
        self._started.wait()
        if self._start_error is not None:
            raise self._start_error
        camera.start()

    def _control_main(self) -> None:
        try:
            if self.realtime_priority is not None:
                set_fifo_priority(self.realtime_priority)
        except ConfigError as exc:
            self._start_error = exc
            self._finished.set()
            return
        finally:
            self._started.set()
        try:
            self.control.run(self._halt)
        except Exception as exc:  # the loop is gone: say why; close() disables the drive
            self.control_error = f"control loop failed: {type(exc).__name__}: {exc}"
            self.request_stop(self.control_error)
        finally:
            self._finished.set()

    def _camera_main(self) -> None:
        if self.realtime_priority is not None:
            # Below the control loop, but above ordinary processes: a camera thread preempted
            # by the machine's other work while it holds the GIL would hold up the control loop.
            set_fifo_priority(max(1, self.realtime_priority - 1))
        self.localization.run(self._halt, lambda: self.stop.reason is not None)

    def request_stop(self, reason: str) -> None:
        """Begin the stop: fast ramp to zero, then disable frames (the control loop keeps
        ticking until the driver is disabled). Atomic and safe from a signal handler: the first
        caller's reason is kept."""
        self.stop.request(reason)

    def request_reset(self) -> None:
        """Ask for the explicit reset of a latched drive fault (the safety model's only way
        back to motion). The control loop tries it at its next cycle: the supervisor refuses
        while the drive's feedback is stale or during shutdown, and a fault the unit still
        reports latches again at its next frame. The outcome is ``control.last_reset`` (and
        ``status().reset``). Safe from a signal handler."""
        self.control.reset_requested.set()

    @property
    def finished(self) -> bool:
        """True once the control loop has ended."""
        return self._finished.is_set()

    def wait(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for the control loop to end; True when it has."""
        return self._finished.wait(timeout_s)

    def run(
        self,
        *,
        duration_s: float | None = None,
        status_period_s: float = 0.25,
        on_status: Callable[[StatusSnapshot], None] | None = None,
    ) -> RunSummary:
        """Start, report the status every ``status_period_s``, stop after ``duration_s`` (or on
        a stop condition / :meth:`request_stop`), then close everything."""
        policy = os.sched_getscheduler(0)
        param = os.sched_getparam(0)
        try:
            if self.realtime_priority is not None:
                # No thread of this process may hold the GIL while preempted by other processes.
                set_fifo_priority(max(1, self.realtime_priority - 2))
            self.start()
            start_ns = self.clock.now_ns()
            while not self.wait(status_period_s):
                if on_status is not None:
                    on_status(self.status())
                elapsed_s = (self.clock.now_ns() - start_ns) / NS_PER_S
                if duration_s is not None and elapsed_s >= duration_s:
                    self.request_stop(f"duration {duration_s:g} s reached")
            if on_status is not None:
                on_status(self.status())
        finally:
            summary = self.close()
            os.sched_setscheduler(0, policy, param)
        return summary

    def close(self) -> RunSummary:
        """Stop the threads (after the shutdown ramp when one is under way), close the source,
        the localizer workers, the drive (disable frames if not sent yet, bus shutdown) and the
        recording (what is queued is written first). Safe to call twice."""
        if not self._closed:
            self._closed = True
            self.request_stop("closed")
            control = self._threads[0] if self._threads else None
            if control is not None:
                control.join(timeout=(SHUTDOWN_WAIT_NS / NS_PER_S) + 1.0)
            self._halt.set()
            self.localization.source.close()
            for thread in self._threads:
                thread.join(timeout=5.0)
            self.localization.localizer.close()
            self.drive.close()
            if self.imu is not None:
                self.imu.close()
            if self.recording is not None:
                self.recording.close()
        return self.summary()
