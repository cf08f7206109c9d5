"""A Joy Unit peer that speaks any profile on any python-can bus.

It takes command frames, applies motor lag and acceleration limits, integrates differential-drive
kinematics (with optional seeded wheel-radius error, track error, slip and encoder noise),
publishes feedback and status at the profile's cycle times, enforces its own command timeout and
keeps the ground-truth pose. It is stepped by whoever owns time: ``sim.step(now_ns)`` processes the
frames received since the last step and publishes every frame due up to ``now_ns``. Tests step it
with a :class:`~robotstack.clock.ManualClock` on the ``virtual`` interface; ``robotstack joyunit
sim`` runs it with :func:`run_simulator` on a real bus.

Frames carry ``timestamp`` = their due time on the simulator's clock (seconds); a bus that keeps
sender stamps (``virtual`` with ``preserve_timestamps=True``) delivers them as they are, a kernel
bus replaces them with its own receive stamps.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import can
import numpy as np

from robotstack.clock import NS_PER_S, Clock, ns_to_seconds
from robotstack.drivers.joyunit.codec import MalformedFrameError, ProfileCodec
from robotstack.drivers.joyunit.odometry import integrate_arc
from robotstack.drivers.joyunit.profile import FeedbackKind, Profile
from robotstack.geometry import Pose2D

#: Physics sub-step (ns).
SUBSTEP_NS = 2_000_000
#: How far (ns) the real-time runner lets the simulator fall behind its clock before it skips.
MAX_LAG_NS = 500_000_000
#: An ID no profile uses for anything, for malformed "unknown ID" frames.
UNKNOWN_ID = 0x7FE


@dataclass(frozen=True)
class SimNoise:
    """Imperfections of the simulated drive (all zero: an ideal drive).

    - ``left_radius_error`` / ``right_radius_error``: true radius = nominal × (1 + error).
    - ``track_error``: true effective track = nominal × (1 + error) (tyre scrub).
    - ``slip_sigma``: standard deviation of the per-sub-step longitudinal slip fraction per wheel.
    - ``encoder_noise_counts``: standard deviation (counts) of the reported counter.
    - ``speed_noise_rad_s``: standard deviation of reported wheel speeds.
    """

    left_radius_error: float = 0.0
    right_radius_error: float = 0.0
    track_error: float = 0.0
    slip_sigma: float = 0.0
    encoder_noise_counts: float = 0.0
    speed_noise_rad_s: float = 0.0

    @staticmethod
    def realistic() -> SimNoise:
        """Imperfections giving an odometry drift of roughly 1-2 % of distance, with yaw drift."""
        return SimNoise(
            left_radius_error=0.004,
            right_radius_error=0.0035,
            track_error=0.01,
            slip_sigma=0.01,
            encoder_noise_counts=2.0,
            speed_noise_rad_s=0.01,
        )


@dataclass(frozen=True)
class SimFaults:
    """Injected faults (see :meth:`JoyUnitSimulator.inject`).

    - ``fault_code``: fault bits reported in the status frame (nonzero also means fault state).
    - ``estop``: report the emergency stop.
    - ``silent``: publish nothing.
    - ``drop_fraction``: fraction of published frames lost.
    - ``delay_s``: extra delay of every published frame.
    - ``malformed_fraction``: fraction of feedback frames replaced by a malformed frame
      (cycling: too short, unknown ID, out-of-range values).
    """

    fault_code: int = 0
    estop: bool = False
    silent: bool = False
    drop_fraction: float = 0.0
    delay_s: float = 0.0
    malformed_fraction: float = 0.0


@dataclass
class SimCounters:
    """What the simulator received and sent."""

    commands: int = 0
    malformed_commands: int = 0
    stale_counters: int = 0
    ignored_frames: int = 0
    sent: int = 0
    dropped: int = 0
    malformed_sent: int = 0
    command_timeouts: int = 0
    send_errors: int = 0
    skipped_ns: int = 0


class JoyUnitSimulator:
    """The simulated drive; see the module docstring.

    Keyword-only arguments: ``bus`` (python-can bus, receives commands, sends feedback),
    ``profile``, ``clock`` (optional: then ``step()`` may omit ``now_ns``, and the start time is
    the clock's now) or ``start_ns`` (the time at construction), ``noise`` and ``seed`` (for
    slip and encoder noise), ``initial_counts`` (encoder counters at start, e.g. near wraparound),
    ``motor_time_constant_s`` (first-order motor lag), ``max_wheel_accel_m_s2`` (per wheel),
    ``command_timeout_s`` (its own: no valid command for that long → stop and leave host control),
    ``battery_voltage_v``.
    """

    def __init__(
        self,
        *,
        bus: can.BusABC,
        profile: Profile,
        clock: Clock | None = None,
        start_ns: int | None = None,
        noise: SimNoise | None = None,
        seed: int = 0,
        initial_counts: tuple[int, int] = (0, 0),
        initial_pose: Pose2D | None = None,
        motor_time_constant_s: float = 0.08,
        max_wheel_accel_m_s2: float = 2.0,
        command_timeout_s: float = 0.25,
        battery_voltage_v: float = 25.2,
    ) -> None:
        if start_ns is None:
            start_ns = 0 if clock is None else clock.now_ns()
        self.bus = bus
        self.profile = profile
        self.clock = clock
        self.codec = ProfileCodec(profile)
        self.noise = noise or SimNoise()
        self.faults = SimFaults()
        self.counters = SimCounters()
        self._rng = np.random.default_rng(seed)
        self._tau_s = motor_time_constant_s
        self._max_accel = max_wheel_accel_m_s2
        self._timeout_ns = round(command_timeout_s * NS_PER_S)
        self.battery_voltage_v = battery_voltage_v
        geometry = profile.geometry
        self._radius = geometry.wheel_radius_m
        self._true_radii = (
            self._radius * (1.0 + self.noise.left_radius_error),
            self._radius * (1.0 + self.noise.right_radius_error),
        )
        self._true_track = geometry.track_width_m * (1.0 + self.noise.track_error)
        per_rev = geometry.counts_per_wheel_rev
        self._counts_per_rad = None if per_rev is None else per_rev / math.tau
        self._angle_rad = [0.0, 0.0]
        self._count_base = initial_counts
        self._wheel_rad_s = [0.0, 0.0]
        self._target_rad_s = [0.0, 0.0]
        self.ground_truth = initial_pose or Pose2D.identity()
        self._now_ns = start_ns
        self._last_command_ns: int | None = None
        self._last_counter: int | None = None
        self.host_control = False
        self._outbox: list[tuple[int, can.Message]] = []
        self._malformed_kind = 0
        self._out_of_range = self._find_out_of_range()
        self._due = {"feedback": start_ns, "status": start_ns}
        if profile.battery is not None and profile.battery.cycle_time_s is not None:
            self._due["battery"] = start_ns
        bus.set_filters(profile.can_filters((profile.command.message.frame_id,)))

    # -- control ---------------------------------------------------------------------------

    def inject(
        self,
        *,
        fault_code: int | None = None,
        estop: bool | None = None,
        silent: bool | None = None,
        drop_fraction: float | None = None,
        delay_s: float | None = None,
        malformed_fraction: float | None = None,
    ) -> SimFaults:
        """Change the injected faults (None keeps a value); returns the faults now active."""
        old = self.faults
        self.faults = SimFaults(
            fault_code=old.fault_code if fault_code is None else fault_code,
            estop=old.estop if estop is None else estop,
            silent=old.silent if silent is None else silent,
            drop_fraction=old.drop_fraction if drop_fraction is None else drop_fraction,
            delay_s=old.delay_s if delay_s is None else delay_s,
            malformed_fraction=(
                old.malformed_fraction if malformed_fraction is None else malformed_fraction
            ),
        )
        return self.faults

    def clear_faults(self) -> None:
        """Remove every injected fault."""
        self.faults = SimFaults()

    @property
    def wheel_speeds_m_s(self) -> tuple[float, float]:
        """Current wheel surface speeds (m/s) at the nominal radius."""
        return (self._wheel_rad_s[0] * self._radius, self._wheel_rad_s[1] * self._radius)

    @property
    def now_ns(self) -> int:
        """The simulator's time (ns) after the last step."""
        return self._now_ns

    @property
    def distance_m(self) -> float:
        """Mean distance rolled by the wheels at their true radius (m), signed."""
        return 0.5 * (
            self._angle_rad[0] * self._true_radii[0] + self._angle_rad[1] * self._true_radii[1]
        )

    # -- stepping --------------------------------------------------------------------------

    def step(self, now_ns: int | None = None) -> None:
        """Advance to ``now_ns`` (default: the clock's now): take received commands, integrate,
        publish due frames."""
        if now_ns is None:
            if self.clock is None:
                raise ValueError("step() without now_ns needs a simulator built with a clock")
            now_ns = self.clock.now_ns()
        if now_ns < self._now_ns:
            raise ValueError(f"simulator time cannot run backwards ({now_ns} < {self._now_ns})")
        self._receive()
        while True:
            name, due = min(self._due.items(), key=lambda item: item[1])
            if due > now_ns:
                break
            self._integrate_to(due)
            self._publish(name, due)
            self._due[name] = due + round(self._cycle_s(name) * NS_PER_S)
        self._integrate_to(now_ns)
        self._flush(now_ns)

    def skip_to(self, t_ns: int) -> None:
        """Jump the simulator's time to ``t_ns`` without integrating: the chair and its encoders
        pause over the skipped time (ground truth and feedback stay consistent), and frames
        due in it are not sent. For a real-time runner that fell behind its clock."""
        if t_ns <= self._now_ns:
            return
        self.counters.skipped_ns += t_ns - self._now_ns
        self._now_ns = t_ns
        for name, due in self._due.items():
            self._due[name] = max(due, t_ns)

    def _cycle_s(self, name: str) -> float:
        profile = self.profile
        if name == "feedback":
            return profile.feedback.cycle_time_s
        if name == "status":
            return profile.status.cycle_time_s
        assert profile.battery is not None and profile.battery.cycle_time_s is not None
        return profile.battery.cycle_time_s

    def _receive(self) -> None:
        while (msg := self.bus.recv(timeout=0)) is not None:
            if msg.arbitration_id != self.profile.command.message.frame_id or msg.is_error_frame:
                self.counters.ignored_frames += 1
                continue
            try:
                command = self.codec.decode_command(msg)
            except MalformedFrameError:
                self.counters.malformed_commands += 1
                continue
            if command.counter is not None and command.counter == self._last_counter:
                self.counters.stale_counters += 1
                continue
            self._last_counter = command.counter
            self.counters.commands += 1
            self._last_command_ns = self._now_ns
            self.host_control = command.enable and not self._faulted
            if self.host_control:
                self._target_rad_s = [
                    command.left_m_s / self._radius,
                    command.right_m_s / self._radius,
                ]
            else:
                self._target_rad_s = [0.0, 0.0]

    @property
    def _faulted(self) -> bool:
        return self.faults.fault_code != 0 or self.faults.estop

    def _integrate_to(self, t_ns: int) -> None:
        while self._now_ns < t_ns:
            dt_ns = min(SUBSTEP_NS, t_ns - self._now_ns)
            self._check_timeout()
            self._physics(dt_ns / NS_PER_S)
            self._now_ns += dt_ns

    def _check_timeout(self) -> None:
        if self._faulted:
            self.host_control = False
            self._target_rad_s = [0.0, 0.0]
            return
        stale = self._last_command_ns is None or (
            self._now_ns - self._last_command_ns > self._timeout_ns
        )
        if stale and self.host_control:
            self.counters.command_timeouts += 1
            self.host_control = False
        if stale:
            self._target_rad_s = [0.0, 0.0]

    def _physics(self, dt_s: float) -> None:
        max_step = self._max_accel / self._radius * dt_s
        alpha = 1.0 - math.exp(-dt_s / self._tau_s)
        ground = []
        for i in (0, 1):
            old = self._wheel_rad_s[i]
            change = alpha * (self._target_rad_s[i] - old)
            new = old + max(-max_step, min(max_step, change))
            self._wheel_rad_s[i] = new
            rotation = 0.5 * (old + new) * dt_s
            self._angle_rad[i] += rotation
            slip = self._rng.normal(0.0, self.noise.slip_sigma) if self.noise.slip_sigma else 0.0
            ground.append(rotation * self._true_radii[i] * (1.0 - slip))
        ds = 0.5 * (ground[0] + ground[1])
        dtheta = (ground[1] - ground[0]) / self._true_track
        self.ground_truth = integrate_arc(self.ground_truth, ds, dtheta)

    # -- publishing ------------------------------------------------------------------------

    def _publish(self, name: str, due_ns: int) -> None:
        if self.faults.silent:
            return
        stamp_s = ns_to_seconds(due_ns)
        if name == "feedback":
            msg = self._feedback_frame(stamp_s)
            if self._rng.random() < self.faults.malformed_fraction:
                msg = self._malformed(msg)
        elif name == "status":
            msg = self._status_frame(stamp_s)
        else:
            msg = self.codec.encode_battery(self.battery_voltage_v, stamp_s=stamp_s)
        if self.faults.drop_fraction and self._rng.random() < self.faults.drop_fraction:
            self.counters.dropped += 1
            return
        self._outbox.append((due_ns + round(self.faults.delay_s * NS_PER_S), msg))

    def _feedback_frame(self, stamp_s: float) -> can.Message:
        if self.profile.feedback.kind is FeedbackKind.ENCODER_COUNTS:
            assert self._counts_per_rad is not None
            counts = []
            for i in (0, 1):
                noise = self.noise.encoder_noise_counts
                jitter = self._rng.normal(0.0, noise) if noise else 0.0
                counts.append(
                    self._count_base[i]
                    + math.floor(self._angle_rad[i] * self._counts_per_rad + jitter)
                )
            return self.codec.encode_feedback_counts(counts[0], counts[1], stamp_s=stamp_s)
        sigma = self.noise.speed_noise_rad_s
        speeds = [s + (self._rng.normal(0.0, sigma) if sigma else 0.0) for s in self._wheel_rad_s]
        return self.codec.encode_feedback_speeds(speeds[0], speeds[1], stamp_s=stamp_s)

    def _status_frame(self, stamp_s: float) -> can.Message:
        states = self.profile.status
        if self._faulted:
            state = states.fault_state
        elif self.host_control:
            state = states.host_control_state
        else:
            state = states.ready_state
        return self.codec.encode_status(
            state=state,
            fault_code=self.faults.fault_code,
            estop=self.faults.estop,
            battery_voltage_v=self.battery_voltage_v,
            stamp_s=stamp_s,
        )

    def _malformed(self, msg: can.Message) -> can.Message:
        self.counters.malformed_sent += 1
        kind = self._malformed_kind % 3
        self._malformed_kind += 1
        if kind == 0:
            data = bytes(msg.data[: max(0, len(msg.data) - 3)])
            return can.Message(
                arbitration_id=msg.arbitration_id,
                is_extended_id=msg.is_extended_id,
                data=data,
                timestamp=msg.timestamp,
            )
        if kind == 1:
            return can.Message(
                arbitration_id=UNKNOWN_ID,
                is_extended_id=False,
                data=msg.data,
                timestamp=msg.timestamp,
            )
        if self._out_of_range is None:
            return can.Message(
                arbitration_id=msg.arbitration_id,
                is_extended_id=msg.is_extended_id,
                data=bytes(msg.data[:1]),
                timestamp=msg.timestamp,
            )
        frame_id, extended, data = self._out_of_range
        return can.Message(
            arbitration_id=frame_id, is_extended_id=extended, data=data, timestamp=msg.timestamp
        )

    def _find_out_of_range(self) -> tuple[int, bool, bytes] | None:
        """A frame of a host-received ID whose payload decodes outside the DBC ranges."""
        for frame_id in self.profile.host_rx_ids:
            message = self.profile.database.get_message_by_frame_id(frame_id)
            extended = bool(message.is_extended_frame)
            data = b"\x7f" * message.length
            probe = can.Message(arbitration_id=frame_id, is_extended_id=extended, data=data)
            try:
                self.codec.decode(probe, 0, None)
            except MalformedFrameError:
                return (frame_id, extended, data)
        return None

    def _flush(self, now_ns: int) -> None:
        ready = [item for item in self._outbox if item[0] <= now_ns]
        self._outbox = [item for item in self._outbox if item[0] > now_ns]
        for _, msg in sorted(ready, key=lambda item: item[0]):
            try:
                self.bus.send(msg)
                self.counters.sent += 1
            except can.CanError:
                self.counters.send_errors += 1


def run_simulator(
    sim: JoyUnitSimulator, clock: Clock, stop: threading.Event, *, period_s: float = 0.002
) -> None:
    """Step ``sim`` on ``clock`` every ``period_s`` until ``stop`` is set (blocks; run it in a
    thread or as a process's main loop). A simulator more than ``MAX_LAG_NS`` behind the clock
    (a machine too slow for real time, e.g. under emulation) skips ahead instead of catching up
    frame by frame, so each step stays short and ``stop`` is seen."""
    while not stop.wait(period_s):
        now = clock.now_ns()
        sim.skip_to(now - MAX_LAG_NS)
        sim.step(now)
