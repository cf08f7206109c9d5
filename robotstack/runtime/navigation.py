"""The navigation runtime: the threads around the pure :class:`Navigator`.

- **Control loop** (its own thread, ``control.rate_hz``, woken by ``Event.wait`` timeouts on
  the injected clock): step the simulator peer when there is one, poll the drive's feedback into
  wheel odometry, run the selector step of every frame the camera thread has localized since the
  last cycle, ask the navigator for this cycle's command (the last map→odom correction moved by
  the newest odometry, REP-105), give it to the driver as the setpoint and tick the driver
  (supervisor, smoother, CAN frame). It owns the navigator: no lock guards it, and the control
  loop never waits for the camera or the recorder.
- **Camera thread**: read the stereo source, put the frame's stamp on the stack clock (a replayed
  source is paced to its recorded rate), run the front end and every map localizer (in this
  process, or in a worker process: :mod:`robotstack.runtime.worker`) and hand the estimates to
  the control loop through a queue whose ``put`` never blocks.
- **Recording** (:mod:`robotstack.runtime.recording_queue`): every record (the raw CAN frames
  too, from the driver's frame listener) goes on a bounded queue drained by a thread of its own
  that owns the recorder, so image encoding and file writes never hold up the control loop; a
  record beyond the bound is dropped and counted per channel (status line and summary).

Stops, each stated in :class:`StatusSnapshot`: no valid map / stale pose / stale odometry (the
navigator commands zero in the next control cycle); the camera stream ended or failed (zero at
once, then the run ends); a CAN or drive fault (the driver's supervisor stops and latches); goal
reached; :meth:`NavigationRuntime.request_stop` (SIGINT/SIGTERM in the CLI): fast ramp to zero,
disable frames, bus closed.

Tests drive :meth:`NavigationRuntime.control_step` and :meth:`NavigationRuntime.camera_step`
directly with a :class:`~robotstack.clock.ManualClock`; :meth:`NavigationRuntime.start` runs the
threads on a real clock.
"""

from __future__ import annotations

import collections
import enum
import gc
import os
import queue
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from robotstack.clock import NS_PER_S, Clock
from robotstack.drivers.joyunit.driver import TickResult
from robotstack.drivers.joyunit.realtime import set_fifo_priority
from robotstack.drivers.zed2.frames import StereoFrame, StereoSource
from robotstack.errors import ConfigError
from robotstack.estimate import PoseEstimate
from robotstack.localizers.contract import LocalizerKind
from robotstack.plugins import PluginManager
from robotstack.runtime import assembly
from robotstack.runtime.assembly import Drive
from robotstack.runtime.navigator import LocalizationStep, NavCommand, Navigator, NavState
from robotstack.runtime.recorder import Recorder, can_frame_listener
from robotstack.runtime.recording_queue import RecordingQueue
from robotstack.runtime.robot_config import FILE_SOURCE_SCHEMES, RobotConfig

#: A replayed frame this far (ns) behind its time when read is dropped: localization slower
#: than the recording skips frames instead of falling ever further behind.
REPLAY_MAX_LAG_NS = 100_000_000
#: How long (ns) the shutdown ramp may take before the loop is stopped regardless.
SHUTDOWN_WAIT_NS = 3 * NS_PER_S
#: Window (ns) over which the localization rate is measured.
RATE_WINDOW_NS = 2 * NS_PER_S
#: Where localization runs: in the camera thread, or in a worker process.
LOCALIZATION_MODES = ("thread", "process")
#: Control cycles whose lateness is kept for the summary (2 h at 50 Hz).
LATENESS_KEPT = 360_000
#: Localized frames that may wait for the control loop's selector step; the camera thread skips
#: a frame beyond it (localization faster than the control rate gains nothing).
MAX_PENDING_FRAMES = 2


class CameraState(enum.StrEnum):
    """The camera thread's state."""

    STARTING = "starting"
    RUNNING = "running"
    ENDED = "ended"  # the source returned no more frames
    FAILED = "failed"  # the source raised


@dataclass(frozen=True)
class CameraStatus:
    """The camera thread's state and, when it failed, why (replaced as one, never mutated)."""

    state: CameraState
    error: str | None = None


@dataclass(frozen=True)
class LocalizedFrame:
    """What the camera thread hands to the control loop: the frame (stamp ``stamp_ns`` on the
    stack clock) and every map localizer's estimate for it."""

    stamp_ns: int
    frame: StereoFrame
    estimates: Mapping[str, PoseEstimate]


class FrameLocalizer(Protocol):
    """Runs the front end and the map localizers on one frame (in or out of process)."""

    def localize(self, stamp_ns: int, frame: StereoFrame) -> Mapping[str, PoseEstimate]:
        """Every map localizer's estimate for ``frame`` stamped ``stamp_ns`` (stack clock)."""
        ...

    def close(self) -> None:
        """Release workers (nothing for in-process localization)."""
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


@dataclass(frozen=True)
class StatusSnapshot:
    """What the status line shows. ``state`` is the navigator's state unless something above it
    holds the chair (``fault``, ``camera_stopped``, ``shutdown``); ``reason`` says why.
    Speeds: ``commanded`` (follower, after the navigator's checks) and ``sent`` (smoothed, on
    the bus), each ``(v m/s, omega rad/s)``. ``reset``: the outcome of the last
    :meth:`NavigationRuntime.request_reset` (``None`` before the first)."""

    stamp_ns: int
    state: str
    reason: str
    selected: str | None
    valid: tuple[str, ...]
    selection_status: str
    commanded: tuple[float, float]
    sent: tuple[float, float]
    enabled: bool
    localization_hz: float
    frames: int
    fault: str | None
    camera: str
    cycles: int
    late_max_ms: float
    progress_m: float
    remaining_m: float
    reset: str | None = None
    recording_dropped: int = 0


@dataclass
class RunSummary:
    """How a run went: why it ended, counts, faults (latched trips, a failed control loop), the
    camera's state, ``failed`` (a fault, or the camera or localization failed), the control
    loop's lateness (wake-up time minus deadline, ms) percentiles, and the records the recording
    queue dropped per channel (``recording_error``: the recorder's first failure)."""

    reason: str
    cycles: int
    frames: int
    selections: int
    zero_commands: int
    states: dict[str, int]
    faults: list[str]
    camera: str
    failed: bool = False
    lateness_ms: dict[str, float] = field(default_factory=dict)
    recording_drops: dict[str, int] = field(default_factory=dict)
    recording_error: str | None = None


def lateness_stats(lateness_ns: np.ndarray) -> dict[str, float]:
    """p50/p99/max (ms) of control-loop lateness samples (ns); empty when there are none."""
    if len(lateness_ns) == 0:
        return {}
    ms = lateness_ns / 1e6
    return {
        "p50": float(np.percentile(ms, 50)),
        "p99": float(np.percentile(ms, 99)),
        "max": float(ms.max()),
    }


class NavigationRuntime:
    """The running robot; see the module docstring.

    Keyword-only: ``navigator``, ``drive`` (driver and optional simulator peer), ``source``
    (stereo frames), ``clock`` (stack clock), ``period_ns`` (control period), ``recorder``
    (MCAP / live view, optional; it also gets every raw CAN frame of the drive), ``localizer``
    (default: in this process), ``replay`` (the source is a recording: see :class:`FramePacer`),
    ``realtime_priority`` (SCHED_FIFO 1-99 for the control thread, optional; then the camera
    thread runs one below it, the thread in :meth:`run` and the recording thread two below, a
    localization worker built by :func:`build_runtime` three below: no thread that holds the GIL
    is preempted by the machine's other work while the control loop waits for it).

    Thread ownership: the control thread owns the navigator, the driver's setpoint and every
    ``last_*``/``cycles``/lateness field; the camera thread owns the source, the pacer and
    :attr:`camera`; the recording thread owns the recorder. Other threads only read single
    attributes (each replaced whole) or put on queues.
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
    ) -> None:
        if realtime_priority is not None and not 1 <= realtime_priority <= 99:
            raise ConfigError(
                f"must be in [1, 99], got {realtime_priority}", field="realtime_priority"
            )
        self.navigator = navigator
        self.drive = drive
        self.source = source
        self.clock = clock
        self.period_ns = period_ns
        self.recorder = recorder
        self.recording = RecordingQueue(recorder) if recorder is not None else None
        self.localizer: FrameLocalizer = localizer or InProcessLocalizer(navigator)
        self.realtime_priority = realtime_priority
        self.pacer = FramePacer(replay=replay)
        self.frames_skipped = 0
        self.late_max_ns = 0
        self.control_error: str | None = None
        self.localization_error: str | None = None  # a failed selection step (control thread)
        self.camera = CameraStatus(CameraState.STARTING)
        self.stop_reason: str | None = None
        self.last_cycle: tuple[NavCommand, TickResult] | None = None
        self.cycles = 0
        self.lateness_ns: collections.deque[int] = collections.deque(maxlen=LATENESS_KEPT)
        self._localized: queue.SimpleQueue[LocalizedFrame] = queue.SimpleQueue()
        self._last_localized_ns: int | None = None  # camera thread
        self._frames_handed = 0  # camera thread
        self._frames_taken = 0  # control thread
        if self.recording is not None:  # raw CAN frames, both directions: enqueued only
            drive.driver.add_frame_listener(can_frame_listener(self.recording))
        self._frame_stamps: collections.deque[int] = collections.deque()
        self._halt = threading.Event()  # ends the loops at once (after the shutdown ramp)
        self._reset_requested = threading.Event()
        self.last_reset: str | None = None
        self._finished = threading.Event()  # the control loop has ended
        self._stop_claimed = threading.Lock()  # acquired once, never released: the first stop
        self._stop_at_ns: int | None = None
        self._last_state: str | None = None
        self._threads: list[threading.Thread] = []
        self._start_error: BaseException | None = None
        self._started = threading.Event()
        self._closed = False

    @property
    def camera_state(self) -> CameraState:
        """The camera thread's state."""
        return self.camera.state

    @property
    def camera_error(self) -> str | None:
        """Why the camera thread failed (``None`` unless it did)."""
        return self.camera.error

    @property
    def last_command(self) -> NavCommand | None:
        """The navigator's command of the last control cycle."""
        return self.last_cycle[0] if self.last_cycle is not None else None

    @property
    def last_tick(self) -> TickResult | None:
        """The driver's tick of the last control cycle."""
        return self.last_cycle[1] if self.last_cycle is not None else None

    # -- one control cycle -----------------------------------------------------------------

    def control_step(self, now_ns: int) -> NavCommand:
        """One control cycle at ``now_ns``: simulator, feedback → odometry, the selector steps
        of the frames localized since the last cycle, command, setpoint, driver tick. Returns
        the navigator's command (zero when the camera or a selection step stopped)."""
        driver = self.drive.driver
        simulator = self.drive.simulator
        if simulator is not None:
            simulator.step(now_ns)
        driver.poll()
        for sample in driver.take_feedback():
            self.navigator.on_wheel_feedback(sample.stamp_ns, sample)
        self._select_localized()
        command = self.navigator.command(now_ns)
        if self._reset_requested.is_set():
            self._reset_requested.clear()
            self._reset_fault(now_ns)
        stopped = self._localization_stopped()
        if stopped is not None:
            command = NavCommand(now_ns, 0.0, 0.0, command.state, stopped, command.pose)
        driver.set_velocity(command.v_mps, command.omega_radps)
        tick = driver.tick(now_ns)
        self.last_cycle = (command, tick)
        self.cycles += 1
        if command.state is NavState.GOAL_REACHED:
            self.request_stop("goal reached")
        elif stopped is not None:
            self.request_stop(command.reason)
        self._record_cycle(now_ns, command, tick)
        return command

    def _localization_stopped(self) -> str | None:
        """Why localization has stopped for good (camera ended or failed, a selection step
        failed), or ``None``."""
        if self.localization_error is not None:
            return self.localization_error
        camera = self.camera
        if camera.state in (CameraState.ENDED, CameraState.FAILED):
            return camera.error or "camera stream ended"
        return None

    def _select_localized(self) -> None:
        """One selector step per frame the camera thread localized since the last cycle."""
        while self.localization_error is None:
            try:
                localized = self._localized.get_nowait()
            except queue.Empty:
                return
            self._frames_taken += 1
            try:
                step = self.navigator.on_estimates(localized.stamp_ns, localized.estimates)
            except Exception as exc:  # isolation: a failing selection step stops the chair
                self.localization_error = f"localization step failed: {type(exc).__name__}: {exc}"
                return
            self._record_step(step, localized.frame)

    def _reset_fault(self, now_ns: int) -> None:
        fault = self.drive.driver.fault
        if fault is None:
            self.last_reset = "nothing to reset: no fault latched"
        else:
            refused = self.drive.driver.reset()
            self.last_reset = (
                f"cleared: {fault}" if refused is None else f"refused: {refused} (latched: {fault})"
            )
        if self.recording is not None:
            self.recording.diagnostic(now_ns, f"reset {self.last_reset}", fault=False)

    def _record_cycle(self, now_ns: int, command: NavCommand, tick: TickResult) -> None:
        state = self._state_text(command)
        changed = state != self._last_state
        self._last_state = state
        recording = self.recording
        if recording is None:
            return
        odometry = self.navigator.last_odometry
        recording.command(
            now_ns, (command.v_mps, command.omega_radps), (tick.v_m_s, tick.omega_rad_s)
        )
        if odometry is not None and odometry.pose is not None:
            recording.transforms(
                now_ns,
                self.navigator.map_frame or "map",
                self.navigator.map_to_odom,
                odometry.pose,
            )
        if changed:
            fault = state in ("fault", "camera_stopped")
            recording.diagnostic(now_ns, f"{state}: {self._reason(command)}", fault=fault)

    def _state_text(self, command: NavCommand) -> str:
        if self.stop_reason is not None:
            return "shutdown"
        if self.drive.driver.fault is not None:
            return "fault"
        if self._localization_stopped() is not None:
            return "camera_stopped"
        return command.state.value

    def _reason(self, command: NavCommand) -> str:
        if self.stop_reason is not None:
            return self.stop_reason
        fault = self.drive.driver.fault
        return fault if fault is not None else command.reason

    # -- one camera frame ------------------------------------------------------------------

    def camera_step(self) -> LocalizedFrame | None:
        """Read one frame, localize it in every map and hand it to the control loop (whose next
        cycle runs its selector step); ``None`` when no frame was handed over (the source ended
        or failed, the frame was skipped, or a stop came while a replayed frame was waiting for
        its time)."""
        try:
            frame = self.source.read()
        except Exception as exc:  # isolation: a failing camera must stop the chair, not hang it
            self._camera_failed("camera failed", exc)
            return None
        if frame is None:
            self.camera = CameraStatus(CameraState.ENDED)
            return None
        if self.camera.state is not CameraState.RUNNING:
            self.camera = CameraStatus(CameraState.RUNNING)
        now_ns = self.clock.now_ns()
        stamp_ns = self.pacer.place(frame.stamp_ns, now_ns)
        if self.pacer.replay and now_ns - stamp_ns > REPLAY_MAX_LAG_NS:
            self.frames_skipped += 1  # behind the recording: drop it, as a camera's buffer would
            return None
        if stamp_ns > now_ns and self._halt.wait((stamp_ns - now_ns) / NS_PER_S):
            return None
        if self._last_localized_ns is not None and stamp_ns <= self._last_localized_ns:
            self.frames_skipped += 1  # a repeated stamp: the selector needs increasing ones
            return None
        if self._frames_handed - self._frames_taken >= MAX_PENDING_FRAMES:
            self.frames_skipped += 1  # the control loop has not taken the last ones yet
            return None
        try:
            estimates = self.localizer.localize(stamp_ns, frame)
        except Exception as exc:  # isolation: a failing localization worker stops the chair
            self._camera_failed("localization failed", exc)
            return None
        self._last_localized_ns = stamp_ns
        localized = LocalizedFrame(stamp_ns, frame, estimates)
        self._frames_handed += 1
        self._localized.put(localized)
        done_ns = self.clock.now_ns()
        self._frame_stamps.append(done_ns)
        while self._frame_stamps and self._frame_stamps[0] < done_ns - RATE_WINDOW_NS:
            self._frame_stamps.popleft()
        if self.recording is not None:
            self.recording.image(frame)
        return localized

    def _camera_failed(self, what: str, exc: Exception) -> None:
        """End the camera side with ``what`` and the exception as the reason (the control loop
        then commands zero and ends the run)."""
        self.camera = CameraStatus(CameraState.FAILED, f"{what}: {type(exc).__name__}: {exc}")

    def _record_step(self, step: LocalizationStep, frame: StereoFrame) -> None:
        recording = self.recording
        if recording is None:
            return
        selection = step.selection
        record = {
            "status": selection.status.value,
            "selected": selection.selected,
            "valid": list(selection.trace.valid),
            "v": {name: m.v for name, m in selection.trace.maps.items()},
            "frame_sequence": frame.sequence,
            "frame_stamp_ns": step.stamp_ns,
            "frame_original_stamp_ns": frame.original_stamp_ns
            if frame.original_stamp_ns is not None
            else frame.stamp_ns,
        }
        feedback = self.drive.driver.last_feedback
        if feedback is not None:  # the CAN clock domain next to its mapping (NTP steps show)
            record["feedback_stamp_ns"] = feedback.stamp_ns
            record["feedback_original_stamp_ns"] = feedback.original_stamp_ns
        for estimate in step.estimates.values():
            recording.estimate(estimate)
        if step.odometry is not None:
            recording.estimate(step.odometry)
        recording.selection(step.stamp_ns, record)

    # -- status ----------------------------------------------------------------------------

    def status(self) -> StatusSnapshot:
        """A snapshot for the status line (safe from any thread)."""
        now_ns = self.clock.now_ns()
        cycle = self.last_cycle
        command, tick = cycle if cycle is not None else (None, None)
        step = self.navigator.last_step
        frames = self.navigator.stats.frames
        recent = [s for s in list(self._frame_stamps) if s >= now_ns - RATE_WINDOW_NS]
        rate_hz = len(recent) / (RATE_WINDOW_NS / NS_PER_S)
        follower = self.navigator.follower
        return StatusSnapshot(
            stamp_ns=now_ns,
            state=self._state_text(command) if command is not None else "starting",
            reason=self._reason(command) if command is not None else "no control cycle yet",
            selected=step.selection.selected if step is not None else None,
            valid=step.selection.trace.valid if step is not None else (),
            selection_status=step.selection.status.value if step is not None else "no frame",
            commanded=(command.v_mps, command.omega_radps) if command else (0.0, 0.0),
            sent=(tick.v_m_s, tick.omega_rad_s) if tick else (0.0, 0.0),
            enabled=tick.enable if tick else False,
            localization_hz=rate_hz,
            frames=frames,
            fault=self.drive.driver.fault,
            camera=self.camera.error or self.camera.state.value,
            cycles=self.cycles,
            late_max_ms=self.late_max_ns / 1e6,
            progress_m=follower.progress_m,
            remaining_m=follower.line.length_m - follower.progress_m,
            reset=self.last_reset,
            recording_dropped=sum(self.recording.drops().values()) if self.recording else 0,
        )

    # -- threads ---------------------------------------------------------------------------

    def start(self) -> None:
        """Start the control and camera threads (raises if the control thread cannot get its
        real-time priority)."""
        if self._threads:
            return
        gc.freeze()  # the maps and models built so far never become garbage: skip them in GC
        control = threading.Thread(target=self._control_main, name="nav-control", daemon=True)
        camera = threading.Thread(target=self._camera_main, name="nav-camera", daemon=True)
        self._threads = [control, camera]
        control.start()
        self._started.wait()
        if self._start_error is not None:
            raise self._start_error
        if self.recording is not None:
            # started from this thread: it inherits this thread's policy (two below control)
            self.recording.start()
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
            self._control_loop()
        except Exception as exc:  # the loop is gone: say why; close() disables the drive
            self.control_error = f"control loop failed: {type(exc).__name__}: {exc}"
            self.request_stop(self.control_error)
        finally:
            self._finished.set()

    def _control_loop(self) -> None:
        clock = self.clock
        period = self.period_ns
        next_ns = clock.now_ns()
        while not self._halt.is_set():
            next_ns += period
            wait_ns = next_ns - clock.now_ns()
            if wait_ns > 0 and self._halt.wait(wait_ns / NS_PER_S):
                break
            now = clock.now_ns()
            late = max(0, now - next_ns)
            self.lateness_ns.append(late)
            self.late_max_ns = max(self.late_max_ns, late)
            if now - next_ns > period:
                next_ns = now  # overran by more than a cycle: do not burst to catch up
            self.control_step(now)
            if self.drive.driver.disabled:
                break
            if self._stop_at_ns is not None and now > self._stop_at_ns:
                break  # the ramp did not finish in time: close() sends the disable frames

    def _camera_main(self) -> None:
        if self.realtime_priority is not None:
            # Below the control loop, but above ordinary processes: a camera thread preempted
            # by the machine's other work while it holds the GIL would hold up the control loop.
            set_fifo_priority(max(1, self.realtime_priority - 1))
        while not self._halt.is_set() and self.stop_reason is None:
            self.camera_step()
            if self.camera_state in (CameraState.ENDED, CameraState.FAILED):
                return

    def request_stop(self, reason: str) -> None:
        """Begin the stop: fast ramp to zero, then disable frames (the control loop keeps
        ticking until the driver is disabled). Atomic and safe from a signal handler: the first
        caller's reason is kept, later calls return at once."""
        if not self._stop_claimed.acquire(blocking=False):
            return
        self._stop_at_ns = self.clock.now_ns() + SHUTDOWN_WAIT_NS
        self.stop_reason = reason
        self.drive.driver.begin_shutdown(reason)

    def request_reset(self) -> None:
        """Ask for the explicit reset of a latched drive fault (the safety model's only way
        back to motion). The control loop tries it at its next cycle: the supervisor refuses
        while the drive's feedback is stale or during shutdown, and a fault the unit still
        reports latches again at its next frame. The outcome is :attr:`last_reset` (and
        ``status().reset``). Safe from a signal handler."""
        self._reset_requested.set()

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
        recorder. Safe to call twice."""
        if not self._closed:
            self._closed = True
            if self.stop_reason is None:
                self.request_stop("closed")
            control = self._threads[0] if self._threads else None
            if control is not None:
                control.join(timeout=(SHUTDOWN_WAIT_NS / NS_PER_S) + 1.0)
            self._halt.set()
            self.source.close()
            for thread in self._threads:
                thread.join(timeout=5.0)
            self.localizer.close()
            self.drive.close()
            if self.recording is not None:
                self.recording.close()
        return self.summary()

    def summary(self) -> RunSummary:
        """The run's summary so far."""
        stats = self.navigator.stats
        return RunSummary(
            reason=self.stop_reason or "running",
            cycles=self.cycles,
            frames=stats.frames,
            selections=stats.selections,
            zero_commands=stats.zero_commands,
            states=dict(stats.states),
            faults=[trip.reason for trip in self.drive.supervisor.trips]
            + ([self.control_error] if self.control_error else []),
            camera=self.localization_error or self.camera.error or self.camera.state.value,
            failed=bool(self.drive.supervisor.trips)
            or self.control_error is not None
            or self.localization_error is not None
            or self.camera.state is CameraState.FAILED,
            lateness_ms=lateness_stats(np.array(self.lateness_ns, dtype=np.float64)),
            recording_drops=self.recording.drops() if self.recording is not None else {},
            recording_error=self.recording.error if self.recording is not None else None,
        )


def build_runtime(
    cfg: RobotConfig,
    clock: Clock,
    *,
    recorder: Recorder | None = None,
    manager: PluginManager | None = None,
    localization: str = "thread",
    realtime_priority: int | None = None,
    source: StereoSource | None = None,
) -> NavigationRuntime:
    """Everything a run needs from a robot description: reference line, drive (the simulator
    peer starting at the route's start), pipeline, selector, follower, navigator, camera
    (``source`` instead of ``camera.source`` when given).
    ``localization``: ``thread`` (this process) or ``process`` (the map localizers in a worker
    process, frames through shared memory: :mod:`robotstack.runtime.worker`; this process keeps
    only the wheel odometry, so each map is loaded once). Whatever was opened is closed again when a
    later part fails."""
    if localization not in LOCALIZATION_MODES:
        known = ", ".join(LOCALIZATION_MODES)
        raise ConfigError(f"unknown mode {localization!r} (known: {known})", field="localization")
    line = assembly.load_reference_line(cfg)
    drive = assembly.build_drive(cfg, clock, sim_start=assembly.start_pose(cfg, line))
    opened: list[Callable[[], None]] = [drive.close]
    try:
        localizer: FrameLocalizer | None = None
        map_names: list[str] | None = None
        kinds = None
        if localization == "process":
            from robotstack.runtime.worker import ProcessLocalizer

            # The maps are loaded in the worker only; this process keeps the wheel odometry.
            manager = manager if manager is not None else PluginManager()
            of_kind = assembly.localizer_kinds(cfg, manager)
            map_names = [name for name, kind in of_kind.items() if kind is LocalizerKind.MAP]
            kinds = {LocalizerKind.INTEROCEPTIVE}
            worker_priority = None if realtime_priority is None else max(1, realtime_priority - 3)
            localizer = ProcessLocalizer(cfg, names=map_names, realtime_priority=worker_priority)
            opened.append(localizer.close)
        pipeline = assembly.build_pipeline(cfg, clock, manager, kinds=kinds)
        navigator = assembly.build_navigator(
            cfg,
            pipeline=pipeline,
            selector=assembly.build_selector(cfg, pipeline, map_names=map_names),
            follower=assembly.build_follower(cfg, line),
            limits=drive.limits,
            map_names=map_names,
        )
        camera = source if source is not None else assembly.open_camera(cfg, clock, drive)
        return NavigationRuntime(
            navigator=navigator,
            drive=drive,
            source=camera,
            clock=clock,
            period_ns=assembly.control_period_ns(cfg),
            recorder=recorder,
            localizer=localizer,
            realtime_priority=realtime_priority,
            replay=source is None and cfg.camera.spec.scheme in FILE_SOURCE_SCHEMES,
        )
    except BaseException:
        for close in reversed(opened):
            close()
        raise
