"""The control loop: one cycle of the chair's safety loop, and the loop that times the cycles.

:meth:`ControlLoop.step` at ``now``: :meth:`~ControlLoop.sense` (step the simulator peer when
there is one, poll the drive's feedback into wheel odometry, which it publishes for the selector
steps), then :meth:`~ControlLoop.act` (the map→odom correction of every selector step the
localization loop handed over since the last cycle, the navigator's command — the last correction
moved by the newest odometry, REP-105 — as the driver's setpoint, and the driver's tick:
supervisor, smoother, CAN frame). The loop owns the navigator's odometry and correction (the
selector is the localization loop's) and takes no lock that the camera or the recording thread
takes; records go on the recording queue. :meth:`ControlLoop.run` wakes every period on the
injected clock and keeps the lateness (wake-up time minus deadline) of each cycle.

The demo calls :meth:`~ControlLoop.sense` and :meth:`~ControlLoop.act` itself on a manual clock
with a frame rendered between them, at the simulator's pose of that cycle.
"""

from __future__ import annotations

import collections
import threading
from typing import TYPE_CHECKING, Protocol

from robotstack.clock import NS_PER_S, Clock
from robotstack.drivers.joyunit.driver import TickResult
from robotstack.runtime import run_status
from robotstack.runtime.imu_feed import ImuFeed
from robotstack.runtime.localization_loop import FrameHandoff
from robotstack.runtime.navigator import LocalizationStep, NavCommand, Navigator, NavState
from robotstack.runtime.recorder import Recorder
from robotstack.runtime.records import (
    CommandRecord,
    DiagnosticRecord,
    EstimateRecord,
    ImuRecord,
    SelectionRecord,
    TransformsRecord,
    imu_rows,
)
from robotstack.stereo import StereoFrame

if TYPE_CHECKING:
    from robotstack.runtime.assembly import Drive


class LoopObserver(Protocol):
    """Sees the control loop's results in its thread (the demo's drive record); each call
    must be quick."""

    def on_step(self, now_ns: int, step: LocalizationStep, frame: StereoFrame) -> None:
        """The selector step of ``frame``, taken in the cycle at ``now_ns``."""
        ...

    def on_cycle(self, now_ns: int, command: NavCommand) -> None:
        """The end of the cycle at ``now_ns``: the navigator's command."""
        ...


#: How long (ns) the shutdown ramp may take before the loop is stopped regardless.
SHUTDOWN_WAIT_NS = 3 * NS_PER_S
#: Control cycles whose lateness is kept for the summary (2 h at 50 Hz).
LATENESS_KEPT = 360_000


class StopRequest:
    """The run's one stop: :meth:`request` begins the driver's shutdown (fast ramp to zero,
    then disable frames) once; the first caller's reason is kept. Atomic and safe from a signal
    handler (a lock acquired without waiting and never released)."""

    def __init__(self, drive: Drive, clock: Clock) -> None:
        self._drive = drive
        self._clock = clock
        self._claimed = threading.Lock()
        self.deadline_ns: int | None = None  # the ramp must be over by then (stack clock)
        self.reason: str | None = None

    def request(self, reason: str) -> None:
        """Begin the stop with ``reason`` (later calls return at once)."""
        if not self._claimed.acquire(blocking=False):
            return
        self.deadline_ns = self._clock.now_ns() + SHUTDOWN_WAIT_NS
        self.reason = reason
        self._drive.driver.begin_shutdown(reason)


class ControlLoop:
    """The control side; see the module docstring. Keyword-only: ``navigator``, ``drive``,
    ``clock``, ``period_ns`` (control period), ``handoff`` (frames from the localization loop),
    ``stop`` (the run's stop request), ``recording`` (optional), ``imu`` (optional: polled in
    :meth:`sense`).

    Read from other threads (each replaced whole): :attr:`last_cycle`, :attr:`last_reset`,
    :attr:`cycles`, :attr:`late_max_ns`."""

    def __init__(
        self,
        *,
        navigator: Navigator,
        drive: Drive,
        clock: Clock,
        period_ns: int,
        handoff: FrameHandoff,
        stop: StopRequest,
        recording: Recorder | None = None,
        imu: ImuFeed | None = None,
    ) -> None:
        self.navigator = navigator
        self.imu = imu
        self.drive = drive
        self.clock = clock
        self.period_ns = period_ns
        self.handoff = handoff
        self.stop = stop
        self.recording = recording
        self.cycles = 0
        self.late_max_ns = 0
        self.lateness_ns: collections.deque[int] = collections.deque(maxlen=LATENESS_KEPT)
        self.last_cycle: tuple[NavCommand, TickResult] | None = None
        self.last_reset: str | None = None
        self.reset_requested = threading.Event()
        self.observers: list[LoopObserver] = []
        self._last_state: str | None = None

    @property
    def last_command(self) -> NavCommand | None:
        """The navigator's command of the last cycle."""
        return self.last_cycle[0] if self.last_cycle is not None else None

    @property
    def last_tick(self) -> TickResult | None:
        """The driver's tick of the last cycle."""
        return self.last_cycle[1] if self.last_cycle is not None else None

    def localization_stopped(self) -> str | None:
        """Why localization has stopped for good (the camera ended, or the camera, localization
        or a selection step failed), or ``None``."""
        return self.handoff.status.stopped

    # -- one cycle -------------------------------------------------------------------------

    def step(self, now_ns: int) -> NavCommand:
        """One control cycle at ``now_ns``: :meth:`sense` then :meth:`act`."""
        self.sense(now_ns)
        return self.act(now_ns)

    def sense(self, now_ns: int) -> None:
        """The drive's receive half (:meth:`Drive.sense`: the simulator peer up to ``now_ns``,
        the frames on the bus), the IMU's new samples (when there is an IMU; recorded as one
        ``/imu`` batch), then the wheel feedback into odometry: the gyro samples of a wheel
        interval are in before it."""
        feedback = self.drive.sense(now_ns)
        if self.imu is not None:
            samples = self.imu.poll(now_ns)
            if samples:
                self.navigator.on_imu(now_ns, samples)
                if self.recording is not None:
                    self.recording.record(ImuRecord(now_ns, imu_rows(samples)))
        for sample in feedback:
            self.navigator.on_wheel_feedback(sample.stamp_ns, sample)

    def act(self, now_ns: int) -> NavCommand:
        """The corrections of the selector steps handed over, the command, setpoint and driver
        tick at ``now_ns``. Returns the navigator's command (zero when localization stopped)."""
        self._apply_handed_over(now_ns)
        command = self.navigator.command(now_ns)
        if self.reset_requested.is_set():
            self.reset_requested.clear()
            self._reset_fault(now_ns)
        stopped = self.localization_stopped()
        if stopped is not None:
            command = NavCommand(now_ns, 0.0, 0.0, command.state, stopped, command.pose)
        tick = self.drive.actuate(now_ns, command.v_m_s, command.omega_rad_s)
        self.last_cycle = (command, tick)
        self.cycles += 1
        if command.state is NavState.GOAL_REACHED:
            self.stop.request("goal reached")
        elif stopped is not None:
            self.stop.request(command.reason)
        self._record_cycle(now_ns, command, tick)
        for observer in self.observers:
            observer.on_cycle(now_ns, command)
        return command

    def state_text(self, command: NavCommand) -> str:
        """The state shown for ``command`` (see :func:`run_status.state_text`)."""
        return run_status.state_text(
            command,
            stop_reason=self.stop.reason,
            fault=self.drive.driver.fault,
            localization_stopped=self.localization_stopped(),
        )

    def reason(self, command: NavCommand) -> str:
        """Why the state is what it is (see :func:`run_status.state_reason`)."""
        return run_status.state_reason(
            command, stop_reason=self.stop.reason, fault=self.drive.driver.fault
        )

    def _apply_handed_over(self, now_ns: int) -> None:
        while localized := self.handoff.take():
            step = self.navigator.apply(localized.step)
            self._record_step(now_ns, step, localized.frame)
            for observer in self.observers:
                observer.on_step(now_ns, step, localized.frame)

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
            self.recording.record(DiagnosticRecord(now_ns, f"reset {self.last_reset}", False))

    def _record_cycle(self, now_ns: int, command: NavCommand, tick: TickResult) -> None:
        state = self.state_text(command)
        changed = state != self._last_state
        self._last_state = state
        recording = self.recording
        if recording is None:
            return
        odometry = self.navigator.last_odometry
        recording.record(
            CommandRecord(
                now_ns, (command.v_m_s, command.omega_rad_s), (tick.v_m_s, tick.omega_rad_s)
            )
        )
        if odometry is not None and odometry.pose is not None:
            map_frame = self.navigator.map_frame or "map"
            recording.record(
                TransformsRecord(
                    now_ns,
                    odometry.stamp_ns,
                    map_frame,
                    self.navigator.map_to_odom,
                    odometry.pose,
                    self.navigator.map_to_odom_stamp_ns,
                )
            )
        if changed:
            fault = state in ("fault", "camera_stopped")
            recording.record(DiagnosticRecord(now_ns, f"{state}: {self.reason(command)}", fault))

    def _record_step(self, now_ns: int, step: LocalizationStep, frame: StereoFrame) -> None:
        recording = self.recording
        if recording is None:
            return
        for estimate in step.estimates.values():
            recording.record(EstimateRecord(now_ns, estimate))
        if step.odometry is not None:
            recording.record(EstimateRecord(now_ns, step.odometry))
        feedback = self.drive.driver.last_feedback
        recording.record(
            SelectionRecord(
                now_ns, step.stamp_ns, run_status.selection_record(step, frame, feedback)
            )
        )

    # -- the timed loop --------------------------------------------------------------------

    def run(self, halt: threading.Event) -> None:
        """Cycles every period until ``halt`` is set, the driver is disabled, or the shutdown
        ramp overran its deadline (then the caller's close sends the disable frames)."""
        clock = self.clock
        period = self.period_ns
        next_ns = clock.now_ns()
        while not halt.is_set():
            next_ns += period
            wait_ns = next_ns - clock.now_ns()
            if wait_ns > 0 and halt.wait(wait_ns / NS_PER_S):
                break
            now = clock.now_ns()
            late = max(0, now - next_ns)
            self.lateness_ns.append(late)
            self.late_max_ns = max(self.late_max_ns, late)
            if now - next_ns > period:
                next_ns = now  # overran by more than a cycle: do not burst to catch up
            self.step(now)
            if self.drive.driver.disabled:
                break
            deadline = self.stop.deadline_ns
            if deadline is not None and now > deadline:
                break
