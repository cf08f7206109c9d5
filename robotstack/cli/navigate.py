"""``robotstack navigate --config robot.toml``: run the robot (or its simulation) closed loop."""

from __future__ import annotations

import contextlib
import os
import signal
import time
from collections.abc import Iterator
from pathlib import Path
from types import FrameType

import click
from rich.console import Console
from rich.live import Live
from rich.table import Table
from rich.text import Text

from robotstack.cli.outputs import check_outputs
from robotstack.cli.recording_options import recording_options, staged_recording
from robotstack.clock import MonotonicClock
from robotstack.config import merge
from robotstack.runtime import run_description
from robotstack.runtime.assembly import LOCALIZATION_MODES, build_runtime
from robotstack.runtime.navigation import NavigationRuntime
from robotstack.runtime.recorder import Recorder
from robotstack.runtime.recorders import FanOutRecorder, TumRecorder, ZenohRecorder
from robotstack.runtime.robot_config import RobotConfig, flag_overrides, load_robot_config
from robotstack.runtime.ros2_zenoh import Ros2Layout, Ros2Publisher
from robotstack.runtime.run_status import RunSummary, StatusSnapshot
from robotstack.runtime.zenoh_bridge import ZenohBridge
from robotstack.zenoh_session import open_session

#: Status states shown in red (the chair is held stopped by a fault) or yellow (not moving).
_RED = frozenset({"fault", "camera_stopped"})
_GREEN = frozenset({"following"})


def status_text(status: StatusSnapshot) -> Text:
    """One status line: state and reason, selected map and valid set, speeds, rates, faults."""
    colour = "red" if status.state in _RED else "green" if status.state in _GREEN else "yellow"
    text = Text()
    text.append(f"{status.state:<14}", style=f"bold {colour}")
    text.append(f" {status.reason[:48]:<48} ")
    valid = ",".join(status.valid) or "-"
    text.append(f"map {status.selected or '-'} valid {{{valid}}} ", style="cyan")
    text.append(
        f"v {status.commanded[0]:+.2f}/{status.sent[0]:+.2f} m/s "
        f"w {status.commanded[1]:+.2f}/{status.sent[1]:+.2f} rad/s "
    )
    text.append(f"loc {status.localization_hz:4.1f} Hz  cam {status.camera}  ")
    if status.imu != "off":
        text.append(f"imu {status.imu}  ", style=None if status.imu == "ok" else "yellow")
    text.append(f"{status.progress_m:5.1f}/{status.progress_m + status.remaining_m:.1f} m ")
    text.append(f"late<= {status.late_max_ms:.1f} ms")
    if status.recording_dropped:
        text.append(f"  rec dropped {status.recording_dropped}", style="yellow")
    if status.fault is not None:
        text.append(f"  FAULT {status.fault} (reset: kill -USR1 {os.getpid()})", style="bold red")
    if status.reset is not None:
        text.append(f"  reset {status.reset}")
    return text


def summary_table(summary: RunSummary) -> Table:
    """The run's summary as a table."""
    table = Table(title="navigate", show_header=False)
    table.add_row("ended", summary.reason)
    table.add_row("control cycles", str(summary.cycles))
    table.add_row("frames localized", str(summary.frames))
    table.add_row("valid selections", str(summary.selections))
    table.add_row("zero commands", str(summary.zero_commands))
    table.add_row("states", ", ".join(f"{k} {v}" for k, v in sorted(summary.states.items())))
    table.add_row("camera", summary.camera)
    table.add_row("imu", summary.imu)
    late = summary.lateness_ms
    if late:
        table.add_row(
            "loop lateness",
            f"p50 {late['p50']:.2f} ms  p99 {late['p99']:.2f} ms  max {late['max']:.2f} ms",
        )
    latency = summary.localization_latency_ms
    if latency:
        table.add_row(
            "localization latency",
            f"p50 {latency['p50']:.0f} ms  p99 {latency['p99']:.0f} ms  "
            f"({summary.frames_skipped} frames skipped)",
        )
    if summary.recording_drops or summary.recording_error:
        drops = ", ".join(f"{k} {v}" for k, v in sorted(summary.recording_drops.items()))
        parts = [f"dropped {drops}" if drops else "", summary.recording_error or ""]
        table.add_row("recording", "; ".join(part for part in parts if part))
    table.add_row("faults", "; ".join(summary.faults) or "none")
    return table


def show(live: Live, zenoh_out: ZenohRecorder | None, status: StatusSnapshot) -> None:
    """Refresh the status line; publish the status over Zenoh when enabled."""
    live.update(status_text(status), refresh=True)
    if zenoh_out is not None:
        zenoh_out.status(status)


@contextlib.contextmanager
def stop_runtime_on_signals(runtime: NavigationRuntime) -> Iterator[None]:
    """While inside, SIGINT/SIGTERM begin the runtime's stop (fast ramp, disable, close) and
    SIGUSR1 asks for the reset of a latched drive fault."""

    def handler(signum: int, _frame: FrameType | None) -> None:
        runtime.request_stop(f"signal {signal.Signals(signum).name}")

    def reset(_signum: int, _frame: FrameType | None) -> None:
        runtime.request_reset()

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    previous[signal.SIGUSR1] = signal.signal(signal.SIGUSR1, reset)
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


@click.command("navigate")
@click.option(
    "--config",
    "config_path",
    required=True,
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Robot description TOML (configs/wheelchair.toml, configs/sim.toml).",
)
@click.option(
    "--set", "assignments", multiple=True, metavar="KEY=VALUE", help="Override a config key."
)
@recording_options("every channel of docs/recording.md")
@click.option("--force", is_flag=True, help="Replace an existing --record file and --tum files.")
@click.option(
    "--tum",
    "tum_dir",
    type=click.Path(file_okay=False, path_type=Path),
    help="Write each localizer's trajectory and selected.tum (TUM) into this folder at the end.",
)
@click.option("--zenoh", is_flag=True, help="Publish estimates, selection, status over Zenoh.")
@click.option("--zenoh-listen", multiple=True, metavar="ENDPOINT", help="e.g. tls/0.0.0.0:7447")
@click.option("--zenoh-connect", multiple=True, metavar="ENDPOINT", help="e.g. tcp/10.0.0.2:7447")
@click.option(
    "--zenoh-config",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    default=None,
    help="Zenoh configuration file (JSON5: TLS, user/password, access control) for every "
    "session of the run, over the safe defaults; replaces the robot file's zenoh.config.",
)
@click.option(
    "--zenoh-ros2",
    type=click.Choice([layout.value for layout in Ros2Layout]),
    default=None,
    help="Also publish odom, tf and localizer poses as CDR ROS 2 messages under the robot's "
    "namespace, on zenoh-bridge-ros2dds keys or rmw_zenoh's (docs/distributed.md).",
)
@click.option(
    "--ros-domain-id", type=click.IntRange(0, 232), default=0, show_default=True,
    help="ROS_DOMAIN_ID of the rmw_zenoh keys.",
)  # fmt: skip
@click.option("--duration", type=float, default=None, help="Stop after this many seconds.")
@click.option(
    "--localization",
    type=click.Choice(LOCALIZATION_MODES),
    default="process",
    show_default=True,
    help="Front end and map localizers in a worker process (own GIL) or the camera thread.",
)
@click.option(
    "--realtime-priority",
    type=click.IntRange(1, 99),
    default=None,
    help="SCHED_FIFO priority of the control thread (root/CAP_SYS_NICE).",
)
def navigate(
    *,
    config_path: Path,
    assignments: tuple[str, ...],
    record: Path | None,
    tum_dir: Path | None,
    foxglove: bool,
    foxglove_host: str,
    foxglove_port: int,
    zenoh: bool,
    zenoh_listen: tuple[str, ...],
    zenoh_connect: tuple[str, ...],
    zenoh_config: Path | None,
    zenoh_ros2: str | None,
    ros_domain_id: int,
    duration: float | None,
    localization: str,
    realtime_priority: int | None,
    force: bool,
) -> None:
    """Localize in every map, select one, follow the reference line; SIGINT/SIGTERM stop.

    \b
    Examples:
      robotstack navigate --config configs/sim.toml --duration 60 --record run.mcap
      robotstack navigate --config configs/wheelchair.toml --realtime-priority 20 \\
        --zenoh --zenoh-config configs/zenoh/chair.json5
    """
    flags = flag_overrides(assignments)
    if zenoh_config is not None:
        flags = merge(flags, {"zenoh": {"config": str(zenoh_config.resolve())}})
    cfg = load_robot_config(
        config_path,
        environ=os.environ,
        flags=flags,
        flag_names={"zenoh.config": "--zenoh-config"},
    )
    for warning in cfg.warnings:
        click.echo(f"warning: {warning}", err=True)
    if tum_dir is not None:
        names = TumRecorder.file_names([spec.name for spec in cfg.localizers])
        check_outputs({f"--tum ({name})": tum_dir / name for name in names}, force=force)
    clock = MonotonicClock()
    console = Console(stderr=True)
    recorders: list[Recorder] = []
    zenoh_out: ZenohRecorder | None = None
    session = None
    with staged_recording(
        record, foxglove=foxglove, host=foxglove_host, port=foxglove_port, force=force
    ) as recording:
        try:
            if tum_dir is not None:
                recorders.append(TumRecorder(tum_dir))
            if zenoh:
                session = open_session(
                    listen=zenoh_listen, connect=zenoh_connect, config_file=cfg.zenoh_config
                )
                ros2 = None
                if zenoh_ros2 is not None:
                    ros2 = Ros2Publisher(
                        session,
                        layout=Ros2Layout(zenoh_ros2),
                        namespace=cfg.name,
                        domain_id=ros_domain_id,
                        # ROS stamps are ns since the Unix epoch; the stack clock is monotonic
                        stamp_offset_ns=time.time_ns() - clock.now_ns(),
                    )
                bridge = ZenohBridge(session, robot=cfg.name, clock=clock, ros2=ros2)
                zenoh_out = ZenohRecorder(bridge)
                recorders.append(zenoh_out)
            fan_out = FanOutRecorder(recorders)
            runtime = build_runtime(
                cfg,
                clock,
                recorder=fan_out if recorders or recording.wanted else None,
                localization=localization,
                realtime_priority=realtime_priority,
            )
        except BaseException:
            for opened in recorders:
                opened.close()
            if session is not None:
                session.close()
            raise
        if recording.wanted:  # opened once the runtime is built: a failed start records nothing
            try:
                fan_out.attach(recording.start(clock, console))
                line = runtime.navigator.follower.line.points_m
                for described in run_description.describe(cfg, line, clock.now_ns()):
                    fan_out.record(described)
            except BaseException:
                runtime.close()
                raise
        summary = _run(
            runtime,
            cfg,
            console=console,
            zenoh_out=zenoh_out,
            localization=localization,
            duration=duration,
        )
    if session is not None:
        session.close()
    console.print(summary_table(summary))
    if summary.failed:
        raise click.exceptions.Exit(1)


def _run(
    runtime: NavigationRuntime,
    cfg: RobotConfig,
    *,
    console: Console,
    zenoh_out: ZenohRecorder | None,
    localization: str,
    duration: float | None,
) -> RunSummary:
    """Run until the duration, a stop signal or a fault; the live status line on ``console``."""
    console.print(
        f"navigating {cfg.name!r} ({cfg.source}): {len(runtime.navigator.map_names)} maps, "
        f"control {cfg.control.rate_hz:g} Hz, localization in a {localization}"
    )
    period_s = 1.0 / cfg.control.status_rate_hz
    with (
        stop_runtime_on_signals(runtime),
        # refreshed from the run loop, not from a thread of rich's own (one GIL holder less)
        Live(Text("starting"), console=console, auto_refresh=False) as live,
    ):
        return runtime.run(
            duration_s=duration,
            status_period_s=period_s,
            on_status=lambda status: show(live, zenoh_out, status),
        )
