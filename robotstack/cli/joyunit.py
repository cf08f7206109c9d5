"""``robotstack joyunit``: monitor, drive, simulate, record and replay a Joy Unit CAN bus.

Every command takes ``--profile`` (built-in name or path) and ``--interface``, ``--channel``,
``--bitrate``. SIGINT and SIGTERM end every command cleanly; ``drive`` ramps to zero, sends the
disable frame and closes the bus first.

Exit status: 0 when the command did what was asked (``drive``: the duration elapsed or a signal
stopped it); 1 when ``drive`` stopped on a latched fault (no feedback, a unit fault, a bus error)
or a receive failed; 2 (one ``error:`` line) for bad input: a profile, a receive-only profile
given to ``drive`` or ``sim``, an existing output without ``--force``, an unreadable log.
"""

from __future__ import annotations

import collections
import contextlib
import math
import signal
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any, TypeVar

import can
import click
from rich.console import Console
from rich.live import Live
from rich.table import Table

from robotstack.cli.odometry import (
    calibrated_profile,
    calibration_options,
    load_profile_reporting,
)
from robotstack.cli.recording_options import recording_options, staged_recording
from robotstack.clock import NS_PER_S, Clock, MonotonicClock
from robotstack.drivers.joyunit.bus import DEFAULT_CHANNEL, DEFAULT_INTERFACE, open_bus
from robotstack.drivers.joyunit.codec import MalformedFrameError, ProfileCodec, frame_stamp_ns
from robotstack.drivers.joyunit.driver import JoyUnitDriver
from robotstack.drivers.joyunit.feedback import BatteryReading, DriveStatus, WheelFeedback
from robotstack.drivers.joyunit.logs import LOG_SUFFIXES, LogStats, check_log_path, read_log
from robotstack.drivers.joyunit.odometry import WheelOdometry, unwrap_delta
from robotstack.drivers.joyunit.profile import DEFAULT_PROFILE, Profile
from robotstack.drivers.joyunit.realtime import fifo_priority
from robotstack.drivers.joyunit.simulator import JoyUnitSimulator, SimNoise, run_simulator
from robotstack.errors import ConfigError
from robotstack.estimate import PoseEstimate
from robotstack.outputs import atomic_output
from robotstack.runtime.assembly import build_driver
from robotstack.runtime.records import (
    CommandRecord,
    DiagnosticRecord,
    EstimateRecord,
    TransformsRecord,
)

if TYPE_CHECKING:
    from robotstack.runtime.recorder import Recorder

F = TypeVar("F", bound=Callable[..., Any])
#: Assumed bitrate for the bus-load figure when --bitrate is not given (bit/s).
NOMINAL_BITRATE = 500_000


@contextlib.contextmanager
def stop_on_signals(stop: threading.Event) -> Iterator[list[str]]:
    """Set ``stop`` on SIGINT/SIGTERM while inside; yields the list of signal names received."""
    received: list[str] = []

    def handler(signum: int, _frame: FrameType | None) -> None:
        received.append(signal.Signals(signum).name)
        stop.set()

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield received
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def bus_options(func: F) -> F:
    """--profile, --interface, --channel, --bitrate."""
    options = [
        click.option(
            "--profile",
            default=DEFAULT_PROFILE,
            show_default=True,
            help="Built-in profile name or path to a profile TOML.",
        ),
        click.option("--interface", default=DEFAULT_INTERFACE, show_default=True),
        click.option("--channel", default=DEFAULT_CHANNEL, show_default=True),
        click.option("--bitrate", type=int, default=None, help="Bit rate (bit/s), if settable."),
    ]
    for option in reversed(options):
        func = option(func)
    return func


def _open(
    profile: Profile, interface: str, channel: str, bitrate: int | None, **kwargs: Any
) -> can.BusABC:
    if interface == "virtual":
        kwargs.setdefault("receive_own_messages", False)
    return open_bus(interface=interface, channel=channel, bitrate=bitrate, **kwargs)


def _wait(stop: threading.Event, duration_s: float | None) -> None:
    stop.wait(duration_s)


@click.group()
def joyunit() -> None:
    """Joy Unit X drive over CAN (profiles, driver, simulator, logs).

    \b
    Example:
      robotstack joyunit monitor --channel vcan0
    """


@joyunit.command()
@bus_options
@click.option("--duration", type=float, default=None, help="Stop after this many seconds.")
def monitor(
    *, profile: str, interface: str, channel: str, bitrate: int | None, duration: float | None
) -> None:
    """Live decoded view (listen only: sends nothing).

    \b
    Example:
      robotstack joyunit monitor --interface socketcan --channel can0
    """
    prof = load_profile_reporting(profile)
    codec = ProfileCodec(prof)
    clock = MonotonicClock()
    odometry = WheelOdometry.from_profile(prof)
    bus = _open(prof, interface, channel, bitrate)
    state: dict[str, Any] = {"status": None, "battery": None, "speeds": None}
    counts: collections.Counter[str] = collections.Counter()
    bits: collections.deque[tuple[int, int]] = collections.deque()
    lock = threading.Lock()
    last_fb: list[WheelFeedback] = []

    def on_message(msg: can.Message) -> None:
        now = clock.now_ns()
        with lock:
            counts["frames"] += 1
            overhead = 67 if msg.is_extended_id else 47
            bits.append((now, overhead + 8 * len(msg.data)))
            if msg.is_error_frame:
                counts["error frames"] += 1
                return
            try:
                decoded = codec.decode(msg, frame_stamp_ns(msg), frame_stamp_ns(msg))
            except MalformedFrameError:
                frame_key = (msg.arbitration_id, bool(msg.is_extended_id))
                key = "malformed" if frame_key in prof.all_keys else "other IDs"
                counts[key] += 1
                return
            if isinstance(decoded, WheelFeedback):
                counts["feedback"] += 1
                if last_fb and decoded.speeds_rad_s is None:
                    state["speeds"] = _count_speeds(prof, last_fb[0], decoded)
                elif decoded.speeds_rad_s is not None:
                    radius = prof.geometry.wheel_radius_m
                    state["speeds"] = tuple(s * radius for s in decoded.speeds_rad_s)
                last_fb[:] = [decoded]
                odometry.update(decoded)
            elif isinstance(decoded, DriveStatus):
                counts["status"] += 1
                state["status"] = decoded
                if decoded.battery_voltage_v is not None:
                    state["battery"] = decoded.battery_voltage_v
            elif isinstance(decoded, BatteryReading):
                counts["battery"] += 1
                state["battery"] = decoded.voltage_v

    def render() -> Table:
        with lock:
            now = clock.now_ns()
            while bits and now - bits[0][0] > NS_PER_S:
                bits.popleft()
            load = sum(b for _, b in bits) / (bitrate or NOMINAL_BITRATE)
            table = Table(title=f"joyunit monitor — {prof.name} on {interface}:{channel}")
            table.add_column("item")
            table.add_column("value")
            speeds = state["speeds"]
            table.add_row(
                "wheel speeds (m/s)",
                "-" if speeds is None else f"{speeds[0]:+.3f} {speeds[1]:+.3f}",
            )
            pose = odometry.pose
            table.add_row(
                "odometry (m, rad)", f"x {pose.x:+.3f} y {pose.y:+.3f} yaw {pose.yaw:+.3f}"
            )
            status: DriveStatus | None = state["status"]
            table.add_row("state", "-" if status is None else str(status.state))
            table.add_row("faults", "-" if status is None else (status.fault_reason or "none"))
            battery = state["battery"]
            table.add_row("battery (V)", "-" if battery is None else f"{battery:.2f}")
            for key in ("frames", "feedback", "status", "battery", "malformed", "other IDs"):
                table.add_row(key, str(counts[key]))
            table.add_row("error frames", str(counts["error frames"]))
            table.add_row("odometry rejects", str(odometry.counters.rejected_jumps))
            table.add_row("bus load", f"{100 * load:.1f} % of {bitrate or NOMINAL_BITRATE} bit/s")
            return table

    stop = threading.Event()
    notifier = can.Notifier(bus, [on_message], timeout=0.1)
    try:
        with stop_on_signals(stop), Live(render(), refresh_per_second=4) as live:
            deadline = None if duration is None else clock.now_ns() + round(duration * NS_PER_S)
            while not stop.wait(0.25):
                live.update(render())
                if deadline is not None and clock.now_ns() >= deadline:
                    break
                if notifier.exception is not None:
                    raise ConfigError(f"receive failed: {notifier.exception}", source=channel)
    finally:
        notifier.stop()
        bus.shutdown()


def _count_speeds(
    profile: Profile, previous: WheelFeedback, current: WheelFeedback
) -> tuple[float, float]:
    assert previous.counts is not None and current.counts is not None
    assert current.count_modulus is not None
    dt_s = (current.stamp_ns - previous.stamp_ns) / NS_PER_S
    per_rev = profile.geometry.counts_per_wheel_rev
    if dt_s <= 0 or per_rev is None:
        return (0.0, 0.0)
    radii = (profile.geometry.left_radius_m, profile.geometry.right_radius_m)
    modulus = current.count_modulus
    left, right = (
        unwrap_delta(c, p, modulus) / per_rev * math.tau * r / dt_s
        for c, p, r in zip(current.counts, previous.counts, radii, strict=True)
    )
    return (left, right)


@joyunit.command()
@bus_options
@click.option("--v", "v_m_s", type=float, default=0.0, show_default=True, help="m/s")
@click.option("--omega", "omega_rad_s", type=float, default=0.0, show_default=True, help="rad/s")
@click.option("--duration", type=float, default=3.0, show_default=True, help="s")
@click.option("--rate", "rate_hz", type=float, default=50.0, show_default=True, help="Hz")
@click.option(
    "--realtime-priority",
    type=click.IntRange(1, 99),
    default=None,
    help="Run the control and receive threads SCHED_FIFO at this priority (root/CAP_SYS_NICE).",
)
@recording_options("raw CAN frames, wheel odometry (/tf, pose), commands, diagnostics")
@click.option("--force", is_flag=True, help="Replace an existing --record file.")
@calibration_options
def drive(
    *,
    profile: str,
    interface: str,
    channel: str,
    bitrate: int | None,
    v_m_s: float,
    omega_rad_s: float,
    duration: float,
    rate_hz: float,
    realtime_priority: int | None,
    record: Path | None,
    foxglove: bool,
    foxglove_host: str,
    foxglove_port: int,
    calibration: Path | None,
    left_radius_multiplier: float | None,
    right_radius_multiplier: float | None,
    track_multiplier: float | None,
    force: bool,
) -> None:
    """Drive at (--v, --omega) for --duration s, smoothed and supervised, then stop (exit 1 when a
    fault stopped it).

    \b
    Example:
      robotstack joyunit drive --channel vcan0 --v 0.3 --duration 3 --record drive.mcap
    """
    prof = calibrated_profile(
        load_profile_reporting(profile),
        calibration,
        left_radius_multiplier,
        right_radius_multiplier,
        track_multiplier,
    )
    prof.require_control("joyunit drive")
    clock = MonotonicClock()
    console = Console(stderr=True)
    with staged_recording(
        record, foxglove=foxglove, host=foxglove_host, port=foxglove_port, force=force
    ) as staged:
        bus = _open(prof, interface, channel, bitrate)
        driver = build_driver(bus=bus, profile=prof, clock=clock, rate_hz=rate_hz)
        # opened once the bus and the driver are up: a drive that cannot start records nothing;
        # a recorder that cannot start (a Foxglove port taken) closes the bus it leaves behind
        try:
            recording = (
                DriveRecording(staged.start(clock, console), driver, clock)
                if staged.wanted
                else None
            )
        except BaseException:
            bus.shutdown()
            raise
        if not prof.verified:
            console.print(
                f"[yellow]profile {prof.name!r} is not verified against a real unit "
                "(see its README before driving a real chair)[/yellow]"
            )
        stop = threading.Event()
        reason = "duration elapsed"
        with stop_on_signals(stop) as received:
            try:
                driver.start(realtime_priority=realtime_priority)
                deadline = clock.now_ns() + round(duration * NS_PER_S)
                # Setpoints refresh well inside the command timeout; motion stops if this loop
                # stops.
                while clock.now_ns() < deadline and not stop.wait(0.1):
                    driver.set_velocity(v_m_s, omega_rad_s)
                    if recording is not None:
                        recording.command(clock.now_ns(), (v_m_s, omega_rad_s))
                    latched = driver.fault
                    if latched is not None:
                        reason = f"fault: {latched}"
                        break
                if received:
                    reason = f"signal {received[0]}"
            finally:
                driver.shutdown(reason)
                if recording is not None:
                    recording.close(clock.now_ns(), reason)
    pose = driver.odometry.pose
    click.echo(
        f"stopped ({reason}); odometry x {pose.x:+.3f} m y {pose.y:+.3f} m yaw {pose.yaw:+.3f} rad;"
        f" sent {driver.counters.sent}, feedback {driver.counters.feedback}, "
        f"malformed {driver.counters.malformed}, send errors {driver.counters.send_errors}",
        err=True,
    )
    if driver.fault is not None:
        click.echo(f"error: the drive stopped on a latched fault: {driver.fault}", err=True)
        raise click.exceptions.Exit(1)


class DriveRecording:
    """``drive --record`` / ``--foxglove``: an MCAP file and/or live view with every raw CAN
    frame (both directions), the wheel odometry (``/localizer/wheel-odometry/*`` and
    odom→base_link on ``/tf``), the setpoint next to the last smoothed command sent (``/cmd/*``,
    at the setpoint rate) and the stop or fault (``/diagnostics``). The driver's threads and
    this one share the recorder under a lock."""

    def __init__(self, recorder: Recorder, driver: JoyUnitDriver, clock: Clock) -> None:
        from robotstack.runtime.recorder import can_frame_listener

        self.recorder = recorder
        self.driver = driver
        self.clock = clock
        self.lock = threading.Lock()
        driver.add_frame_listener(can_frame_listener(self.recorder, clock, self.lock))
        driver.callbacks.append(self._odometry)

    def _odometry(self, sample: WheelFeedback, estimate: PoseEstimate) -> None:
        with self.lock:
            now_ns = self.clock.now_ns()
            self.recorder.record(EstimateRecord(now_ns, estimate))
            if estimate.pose is not None:
                self.recorder.record(
                    TransformsRecord(now_ns, estimate.stamp_ns, "map", None, estimate.pose)
                )

    def command(self, stamp_ns: int, setpoint: tuple[float, float]) -> None:
        """The setpoint given now and the last command the driver sent (m/s, rad/s)."""
        tick = self.driver.last_tick
        sent = (0.0, 0.0) if tick is None else (tick.v_m_s, tick.omega_rad_s)
        with self.lock:
            self.recorder.record(CommandRecord(stamp_ns, setpoint, sent))

    def close(self, stamp_ns: int, reason: str) -> None:
        """Record why the drive stopped (a fault when one is latched) and finish the file."""
        fault = self.driver.fault
        with self.lock:
            self.recorder.record(
                DiagnosticRecord(stamp_ns, f"stopped: {reason}", fault is not None)
            )
            self.recorder.close()


@joyunit.command()
@bus_options
@click.option("--noise/--no-noise", default=False, show_default=True, help="Realistic slip/noise.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--duration", type=float, default=None, help="Stop after this many seconds.")
@click.option("--initial-counts", type=int, default=0, help="Start encoder counters here.")
@click.option(
    "--realtime-priority",
    type=click.IntRange(1, 99),
    default=None,
    help="Run the simulator SCHED_FIFO at this priority (root/CAP_SYS_NICE).",
)
def sim(
    *,
    profile: str,
    interface: str,
    channel: str,
    bitrate: int | None,
    noise: bool,
    seed: int,
    duration: float | None,
    initial_counts: int,
    realtime_priority: int | None,
) -> None:
    """Run the Joy Unit simulator peer on the bus until SIGINT/SIGTERM (or --duration).

    \b
    Example:
      robotstack joyunit sim --interface socketcan --channel vcan0 --noise
    """
    prof = load_profile_reporting(profile)
    prof.require_control("joyunit sim")
    clock = MonotonicClock()
    bus = _open(prof, interface, channel, bitrate)
    simulator = JoyUnitSimulator(
        bus=bus,
        profile=prof,
        start_ns=clock.now_ns(),
        noise=SimNoise.realistic() if noise else None,
        seed=seed,
        initial_counts=(initial_counts, initial_counts),
    )
    stop = threading.Event()
    console = Console(stderr=True)
    timer = None if duration is None else threading.Timer(duration, stop.set)
    try:
        with stop_on_signals(stop), fifo_priority(realtime_priority):
            console.print(
                f"simulating {prof.name} on {interface}:{channel} (SIGINT/SIGTERM to stop)"
            )
            if timer is not None:
                timer.start()
            run_simulator(simulator, clock, stop)
    finally:
        if timer is not None:
            timer.cancel()
        bus.shutdown()
    gt = simulator.ground_truth
    c = simulator.counters
    console.print(
        f"simulator stopped: commands {c.commands}, malformed {c.malformed_commands}, "
        f"sent {c.sent}, command timeouts {c.command_timeouts}; "
        f"ground truth x {gt.x:+.3f} y {gt.y:+.3f} yaw {gt.yaw:+.3f}"
    )


@joyunit.command()
@bus_options
@click.argument("file", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--duration", type=float, default=None, help="Stop after this many seconds.")
@click.option("--force", is_flag=True, help="Replace an existing FILE.")
def record(
    *,
    profile: str,
    interface: str,
    channel: str,
    bitrate: int | None,
    file: Path,
    duration: float | None,
    force: bool,
) -> None:
    """Record every frame to FILE (.log candump, .asc, .blf, .trc, .csv, .mf4) until
    SIGINT/SIGTERM. FILE appears only when recording ended without a receive failure.

    \b
    Example:
      robotstack joyunit record drive.log --channel can0 --duration 60
    """
    prof = load_profile_reporting(profile)
    if file.suffix.lower() not in LOG_SUFFIXES:
        raise ConfigError(f"use a {', '.join(LOG_SUFFIXES)} file", source=str(file))
    with atomic_output(file, force=force) as temporary:
        bus = _open(prof, interface, channel, bitrate)
        logger = can.Logger(str(temporary))
        notifier = can.Notifier(bus, [logger], timeout=0.1)
        stop = threading.Event()
        try:
            with stop_on_signals(stop):
                _wait(stop, duration)
        finally:
            notifier.stop()
            logger.stop()
            bus.shutdown()
        if notifier.exception is not None:
            click.echo(f"error: receive failed: {notifier.exception}", err=True)
            raise click.exceptions.Exit(1)
    click.echo(f"recorded to {file}", err=True)


@joyunit.command()
@bus_options
@click.argument("file", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--log-channel", default=None, help="Replay only frames of this log channel.")
@click.option("--only-profile/--all-ids", default=True, show_default=True)
def replay(
    *,
    profile: str,
    interface: str,
    channel: str,
    bitrate: int | None,
    file: Path,
    log_channel: str | None,
    only_profile: bool,
) -> None:
    """Replay FILE onto the bus at its recorded pace (until done or SIGINT/SIGTERM).

    \b
    Example:
      robotstack joyunit replay drive.log --channel vcan0 --log-channel can0
    """
    prof = load_profile_reporting(profile)
    check_log_path(file)
    bus = _open(prof, interface, channel, bitrate)
    stop = threading.Event()
    sent = skipped = 0
    keys = prof.all_keys
    stats = LogStats()
    try:
        with stop_on_signals(stop):
            for msg in can.MessageSync(read_log(file, stats), timestamps=True, skip=60.0):
                if stop.is_set():
                    break
                if (log_channel is not None and str(msg.channel) != log_channel) or (
                    only_profile and (msg.arbitration_id, bool(msg.is_extended_id)) not in keys
                ):
                    skipped += 1
                    continue
                msg.channel = None
                bus.send(msg)
                sent += 1
    finally:
        bus.shutdown()
    bad = f", {stats.bad_lines} lines that are not frames" if stats.bad_lines else ""
    click.echo(f"replayed {sent} frames, skipped {skipped}{bad}", err=True)
