"""The Joy Unit host driver: receives feedback and status, integrates wheel odometry, and sends
the command frame once per control cycle.

One cycle is :meth:`JoyUnitDriver.tick`: take the received frames (from the Notifier, or by
polling the bus when no threads run), check bus health, ask the supervisor what is allowed, let
the smoother shape it, encode and send. The runtime calls ``tick`` from its loop, or
:meth:`JoyUnitDriver.start` runs a python-can Notifier and a control thread at ``rate_hz``. The
command is always sent by this loop, never by a kernel periodic task: if the process hangs, the
commands stop and the unit's own timeout stops the chair.

Safety and smoothing are injected (``supervisor``, ``smoother``) through the small protocols
below, so this module does not import ``robotstack.control``.
"""

from __future__ import annotations

import collections
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import can

from robotstack.clock import NS_PER_S, Clock, StampMapper
from robotstack.drivers.joyunit.bus import describe_error_frame, is_bus_off
from robotstack.drivers.joyunit.codec import MalformedFrameError, ProfileCodec, frame_stamp_ns
from robotstack.drivers.joyunit.feedback import BatteryReading, DriveStatus, WheelFeedback
from robotstack.drivers.joyunit.odometry import WheelOdometry
from robotstack.drivers.joyunit.profile import Profile
from robotstack.drivers.joyunit.realtime import fifo_priority
from robotstack.errors import ConfigError
from robotstack.estimate import PoseEstimate

#: How many feedback samples :meth:`JoyUnitDriver.take_feedback` keeps between calls.
FEEDBACK_BUFFER = 2048
#: Disable frames sent at shutdown (one may be lost on a busy bus).
DISABLE_FRAMES = 3
#: Pause (s) of the receive thread after a failed receive, before it tries again.
RECEIVE_RETRY_S = 0.05


class Decision(Protocol):
    """What a supervisor allows this cycle (see ``robotstack.control.safety.SafetyDecision``)."""

    @property
    def target_v_m_s(self) -> float: ...
    @property
    def target_omega_rad_s(self) -> float: ...
    @property
    def hard(self) -> bool: ...
    @property
    def reason(self) -> str | None: ...


class Supervisor(Protocol):
    """The safety supervisor as the driver uses it (``robotstack.control.safety``)."""

    @property
    def shutting_down(self) -> bool: ...
    @property
    def latched_reason(self) -> str | None: ...

    def setpoint(self, v_m_s: float, omega_rad_s: float, stamp_ns: int) -> None: ...
    def feedback(self, stamp_ns: int) -> None: ...
    def trip(self, reason: str, stamp_ns: int) -> None: ...
    def shutdown(self, reason: str) -> None: ...
    def reset(self, now_ns: int) -> str | None: ...
    def evaluate(self, now_ns: int) -> Decision: ...


class Shaped(Protocol):
    """A smoothed command (see ``robotstack.control.smoother.VelocityState``)."""

    @property
    def v_m_s(self) -> float: ...
    @property
    def omega_rad_s(self) -> float: ...
    @property
    def is_stopped(self) -> bool: ...


class Smoother(Protocol):
    """The velocity smoother as the driver uses it (``robotstack.control.smoother``)."""

    def step(
        self, target_v_m_s: float, target_omega_rad_s: float, dt_s: float, *, hard: bool = False
    ) -> Shaped: ...


@dataclass
class DriverCounters:
    """Frame and error counters of a driver."""

    received: int = 0
    feedback: int = 0
    status: int = 0
    battery: int = 0
    malformed: int = 0
    unknown_ids: int = 0
    error_frames: int = 0
    sent: int = 0
    send_errors: int = 0
    handler_errors: int = 0
    listener_errors: int = 0
    receive_errors: int = 0
    ticks: int = 0


@dataclass(frozen=True, slots=True)
class TickResult:
    """What one cycle sent: velocities (m/s, rad/s), enable flag, and why motion is limited."""

    stamp_ns: int
    v_m_s: float
    omega_rad_s: float
    enable: bool
    reason: str | None


FeedbackCallback = Callable[[WheelFeedback, PoseEstimate], None]
#: Called with every frame the driver receives or sends: the python-can message
#: (``msg.is_rx`` tells the direction), its stack-clock stamp (ns) and its original stamp in the
#: interface's clock domain (ns; the kernel's wall-clock stamp on SocketCAN, ``None`` for sent
#: frames and frames without one).
FrameListener = Callable[[can.Message, int, int | None], None]


class JoyUnitDriver:
    """Host side of the Joy Unit link; see the module docstring.

    Keyword-only: ``bus`` (an open python-can bus; the driver installs the profile's receive
    filters), ``profile``, ``clock`` (stack clock), ``supervisor``, ``smoother``, ``rate_hz``
    (control-loop rate, default 50), ``odometry`` (default: one built from the profile),
    ``on_frame`` (a :data:`FrameListener`, e.g. a recorder; more with
    :meth:`add_frame_listener`).
    """

    def __init__(
        self,
        *,
        bus: can.BusABC,
        profile: Profile,
        clock: Clock,
        supervisor: Supervisor,
        smoother: Smoother,
        rate_hz: float = 50.0,
        odometry: WheelOdometry | None = None,
        on_frame: FrameListener | None = None,
    ) -> None:
        if not 1.0 <= rate_hz <= 1000.0:
            raise ConfigError(
                f"control rate must be in [1, 1000] Hz, got {rate_hz}", field="rate_hz"
            )
        self.bus = bus
        self.profile = profile
        self.codec = ProfileCodec(profile)
        self.clock = clock
        self.supervisor = supervisor
        self.smoother = smoother
        self.period_ns = round(NS_PER_S / rate_hz)
        self.odometry = odometry or WheelOdometry.from_profile(profile)
        self.counters = DriverCounters()
        self.stamps = StampMapper()
        self.status: DriveStatus | None = None
        self.battery_voltage_v: float | None = None
        self.last_feedback: WheelFeedback | None = None
        self.last_tick: TickResult | None = None
        self.disabled = False
        self.callbacks: list[FeedbackCallback] = []
        self.frame_listeners: list[FrameListener] = [] if on_frame is None else [on_frame]
        self._rx_ids = frozenset(profile.host_rx_ids)
        self._lock = threading.RLock()
        self._feedback: collections.deque[WheelFeedback] = collections.deque(maxlen=FEEDBACK_BUFFER)
        self._counter = 0
        self._last_tick_ns: int | None = None
        self._notifier: can.Notifier | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._closed = False
        self.tick_stamps_ns: collections.deque[int] = collections.deque(maxlen=100_000)
        bus.set_filters(profile.can_filters(profile.host_rx_ids))

    # -- receive ---------------------------------------------------------------------------

    def on_message_received(self, msg: can.Message) -> None:
        """Handle one received frame (python-can Listener interface; also used when polling).

        Never raises: an unexpected error is counted and latches the supervisor."""
        received_ns = self.clock.now_ns()
        try:
            with self._lock:
                original_ns = frame_stamp_ns(msg) if msg.timestamp > 0 else None
                stamp_ns = (
                    received_ns
                    if original_ns is None
                    else self.stamps.map(original_ns, received_ns)
                )
                self._notify_frame(msg, stamp_ns, original_ns)
                self._handle(msg, stamp_ns, original_ns)
        except Exception as exc:  # isolate: a handler bug must stop the chair, not the thread
            self.counters.handler_errors += 1
            self.supervisor.trip(f"receive handler error: {type(exc).__name__}: {exc}", received_ns)

    def add_frame_listener(self, listener: FrameListener) -> None:
        """Call ``listener`` for every frame received or sent from now on (see
        :data:`FrameListener`). It runs in the receive or control thread with the driver's lock
        held: keep it short. A listener that raises is counted in
        ``counters.listener_errors`` and does not stop the chair (it only records)."""
        with self._lock:
            self.frame_listeners.append(listener)

    def _notify_frame(self, msg: can.Message, stamp_ns: int, original_ns: int | None) -> None:
        for listener in self.frame_listeners:
            try:
                listener(msg, stamp_ns, original_ns)
            except Exception:  # isolation: recording must not stop the drive; counted
                self.counters.listener_errors += 1

    def on_error(self, exc: Exception) -> None:
        """A receive in the Notifier's thread failed (python-can Listener interface): latch, and
        keep the thread receiving, so that after a transient failure (a link set down and up
        again: ENETDOWN) an explicit reset brings feedback and motion back. Waits
        ``RECEIVE_RETRY_S`` so a persistent failure does not spin."""
        self.counters.receive_errors += 1
        self.supervisor.trip(
            f"CAN receive failed: {type(exc).__name__}: {exc}", self.clock.now_ns()
        )
        self._stop.wait(RECEIVE_RETRY_S)

    def _receive_thread_dead(self) -> bool:
        notifier = self._notifier
        if notifier is None:
            return False
        threads = [r for r in notifier._readers if isinstance(r, threading.Thread)]
        return any(not thread.is_alive() for thread in threads)

    def stop(self) -> None:
        """python-can Listener interface (nothing to release)."""

    def __call__(self, msg: can.Message) -> None:
        self.on_message_received(msg)

    def _handle(self, msg: can.Message, stamp_ns: int, original_ns: int | None) -> None:
        counters = self.counters
        counters.received += 1
        if msg.is_error_frame:
            counters.error_frames += 1
            self.supervisor.trip(f"CAN error frame: {describe_error_frame(msg)}", stamp_ns)
            return
        if msg.arbitration_id not in self._rx_ids:
            counters.unknown_ids += 1
            return
        try:
            decoded = self.codec.decode(msg, stamp_ns, original_ns)
        except MalformedFrameError:
            counters.malformed += 1
            return
        if isinstance(decoded, WheelFeedback):
            counters.feedback += 1
            self._on_feedback(decoded)
        elif isinstance(decoded, DriveStatus):
            counters.status += 1
            self.status = decoded
            if decoded.battery_voltage_v is not None:
                self.battery_voltage_v = decoded.battery_voltage_v
            reason = decoded.fault_reason
            if reason is not None:
                self.supervisor.trip(f"drive reports {reason}", stamp_ns)
        elif isinstance(decoded, BatteryReading):
            counters.battery += 1
            self.battery_voltage_v = decoded.voltage_v

    def _on_feedback(self, sample: WheelFeedback) -> None:
        self.last_feedback = sample
        self._feedback.append(sample)
        estimate = self.odometry.update(sample)
        self.supervisor.feedback(sample.stamp_ns)
        for callback in self.callbacks:
            callback(sample, estimate)

    def poll(self) -> int:
        """Handle every frame waiting on the bus without blocking (thread-less use); returns how
        many were handled. A failing receive latches the supervisor."""
        handled = 0
        while True:
            try:
                msg = self.bus.recv(timeout=0)
            except (can.CanError, OSError) as exc:
                self.supervisor.trip(f"CAN receive failed: {exc}", self.clock.now_ns())
                return handled
            if msg is None:
                return handled
            self.on_message_received(msg)
            handled += 1

    def take_feedback(self) -> list[WheelFeedback]:
        """Feedback samples received since the last call (oldest first), for the runtime."""
        with self._lock:
            samples = list(self._feedback)
            self._feedback.clear()
            return samples

    @property
    def estimate(self) -> PoseEstimate | None:
        """The latest wheel-odometry estimate (frame ``odom``)."""
        return self.odometry.estimate

    # -- command ---------------------------------------------------------------------------

    def set_velocity(self, v_m_s: float, omega_rad_s: float) -> None:
        """A fresh setpoint (m/s, rad/s) for the next cycles, stamped now."""
        self.supervisor.setpoint(v_m_s, omega_rad_s, self.clock.now_ns())

    @property
    def fault(self) -> str | None:
        """The latched fault that holds the drive stopped, None when there is none."""
        return self.supervisor.latched_reason

    def reset(self) -> str | None:
        """Clear a latched fault (None) or say why not."""
        return self.supervisor.reset(self.clock.now_ns())

    def tick(self, now_ns: int | None = None) -> TickResult:
        """Run one control cycle at ``now_ns`` (default: the clock's now) and send the command."""
        now = self.clock.now_ns() if now_ns is None else now_ns
        if self._notifier is None:
            self.poll()
        with self._lock:
            return self._tick(now)

    def _tick(self, now: int) -> TickResult:
        self.counters.ticks += 1
        self.tick_stamps_ns.append(now)
        if self._receive_thread_dead():
            notifier = self._notifier
            reason = notifier.exception if notifier is not None else None
            self.supervisor.trip(f"CAN receive thread stopped: {reason}", now)
        if is_bus_off(self.bus):
            self.supervisor.trip("CAN bus-off", now)
        last = self._last_tick_ns
        dt_s = self.period_ns / NS_PER_S if last is None else max(0, now - last) / NS_PER_S
        self._last_tick_ns = now
        decision = self.supervisor.evaluate(now)
        shaped = self.smoother.step(
            decision.target_v_m_s, decision.target_omega_rad_s, dt_s, hard=decision.hard
        )
        finishing = self.supervisor.shutting_down and shaped.is_stopped
        if self.disabled or finishing:
            result = TickResult(now, 0.0, 0.0, False, decision.reason)
            frames = 1 if self.disabled else DISABLE_FRAMES
            for _ in range(frames):
                self._send(result, now)
            self.disabled = True
        else:
            result = TickResult(now, shaped.v_m_s, shaped.omega_rad_s, True, decision.reason)
            self._send(result, now)
        self.last_tick = result
        return result

    def _send(self, result: TickResult, now: int) -> None:
        self._counter += 1
        msg = self.codec.encode_command(
            result.v_m_s,
            result.omega_rad_s,
            enable=result.enable,
            counter=self._counter,
            stamp_s=now / NS_PER_S,
        )
        msg.is_rx = False
        try:
            self.bus.send(msg, timeout=self.period_ns / NS_PER_S)
            self.counters.sent += 1
            self._notify_frame(msg, now, None)
        except (can.CanError, OSError) as exc:
            self.counters.send_errors += 1
            self.supervisor.trip(f"CAN send failed: {exc}", now)

    # -- threads and shutdown ----------------------------------------------------------------

    def start(self, *, realtime_priority: int | None = None) -> None:
        """Start the receive Notifier and the control-loop thread.

        ``realtime_priority`` (1-99) runs both threads with SCHED_FIFO at that priority (Linux;
        needs root or CAP_SYS_NICE): on a loaded machine it keeps the control period within
        about a millisecond (see ``benchmarks/joyunit_jitter.py``). Neither thread busy-waits.
        """
        if self._thread is not None:
            return
        with fifo_priority(realtime_priority):
            self._notifier = can.Notifier(self.bus, [self], timeout=0.1)
            self._stop.clear()
            self._thread = threading.Thread(target=self._loop, name="joyunit-control", daemon=True)
            self._thread.start()

    def _loop(self) -> None:
        next_ns = self.clock.now_ns()
        while not self._stop.is_set():
            next_ns += self.period_ns
            wait_s = (next_ns - self.clock.now_ns()) / NS_PER_S
            if wait_s > 0 and self._stop.wait(wait_s):
                break
            now = self.clock.now_ns()
            if now - next_ns > self.period_ns:
                next_ns = now  # overran by more than a cycle: do not burst to catch up
            self.tick(now)

    def begin_shutdown(self, reason: str) -> None:
        """Start the fast ramp to zero; the tick that finds the drive stopped sends the disable
        frames and sets :attr:`disabled`. Thread-less users keep ticking until then, then
        :meth:`close`."""
        self.supervisor.shutdown(reason)

    def shutdown(self, reason: str, *, max_wait_s: float = 3.0) -> None:
        """Fast ramp to zero, disable frames, close the bus (blocks up to ``max_wait_s`` for the
        ramp when the control thread runs)."""
        self.begin_shutdown(reason)
        thread = self._thread
        if thread is not None:
            deadline = self.clock.now_ns() + round(max_wait_s * NS_PER_S)
            while not self.disabled and self.clock.now_ns() < deadline and thread.is_alive():
                self._stop.wait(self.period_ns / NS_PER_S)
        self.close()

    def close(self) -> None:
        """Stop the threads; send the disable frame if not yet sent; shut the bus down."""
        if self._closed:
            return
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._notifier is not None:
            self._notifier.stop(timeout=1.0)
            self._notifier = None
        if not self.disabled:
            with self._lock:
                now = self.clock.now_ns()
                for _ in range(DISABLE_FRAMES):
                    self._send(TickResult(now, 0.0, 0.0, False, "closing"), now)
                self.disabled = True
        self._closed = True
        self.bus.shutdown()

    def __enter__(self) -> JoyUnitDriver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
