"""What a run shows and reports, as pure functions of the loops' state: the state text and its
reason, the status line's snapshot, the run summary, the ``/selection`` record, and percentiles of
latency samples."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np

from robotstack.drivers.joyunit.driver import TickResult
from robotstack.drivers.joyunit.feedback import WheelFeedback
from robotstack.runtime.navigator import LocalizationStep, NavCommand, NavigatorStats
from robotstack.stereo import StereoFrame


@dataclass(frozen=True)
class StatusSnapshot:
    """What the status line shows. ``state`` is the navigator's state unless something above it
    holds the chair (``fault``, ``camera_stopped``, ``shutdown``); ``reason`` says why.
    Speeds: ``commanded`` (follower, after the navigator's checks) and ``sent`` (smoothed, on
    the bus), each ``(v m/s, omega rad/s)``. ``reset``: the outcome of the last requested reset
    (``None`` before the first); ``recording_dropped``: records the recording queue dropped;
    ``imu``: the IMU's state (``off``, ``ok``, ``stale (...)``, ``missing: ...``)."""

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
    imu: str = "off"


@dataclass
class RunSummary:
    """How a run went: why it ended, counts, faults (latched trips, a failed control loop), the
    camera's state, ``failed`` (a fault, or the camera or localization failed), the control
    loop's lateness (wake-up time minus deadline, ms) and the localization latency (frame stamp
    to estimates handed to the control loop, ms) percentiles, frames the camera side skipped,
    and the records the recording queue dropped per channel (``recording_error``: the
    recorder's first failure), and the IMU's state at the end (``off`` without one)."""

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
    localization_latency_ms: dict[str, float] = field(default_factory=dict)
    frames_skipped: int = 0
    recording_drops: dict[str, int] = field(default_factory=dict)
    recording_error: str | None = None
    imu: str = "off"


def percentiles_ms(samples_ns: Iterable[int]) -> dict[str, float]:
    """p50/p99/max (ms) of latency or lateness samples (ns); empty when there are none."""
    ms = np.array(list(samples_ns), dtype=np.float64) / 1e6
    if len(ms) == 0:
        return {}
    return {
        "p50": float(np.percentile(ms, 50)),
        "p99": float(np.percentile(ms, 99)),
        "max": float(ms.max()),
    }


def state_text(
    command: NavCommand,
    *,
    stop_reason: str | None,
    fault: str | None,
    localization_stopped: str | None,
) -> str:
    """``shutdown`` once a stop was requested, ``fault`` while the drive has one latched,
    ``camera_stopped`` once localization stopped for good, else the navigator's state."""
    if stop_reason is not None:
        return "shutdown"
    if fault is not None:
        return "fault"
    if localization_stopped is not None:
        return "camera_stopped"
    return command.state.value


def state_reason(command: NavCommand, *, stop_reason: str | None, fault: str | None) -> str:
    """The stop's reason, else the latched fault, else the command's own reason."""
    if stop_reason is not None:
        return stop_reason
    return fault if fault is not None else command.reason


def selection_record(
    step: LocalizationStep, frame: StereoFrame, feedback: WheelFeedback | None
) -> dict[str, object]:
    """The ``/selection`` record of one selector step: status, selected map, valid set, v per
    map, the frame's sequence and stamps (stack clock and the source's own), and the newest
    wheel feedback's stamps in both clock domains (an NTP step shows between them)."""
    selection = step.selection
    record: dict[str, object] = {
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
    if feedback is not None:
        record["feedback_stamp_ns"] = feedback.stamp_ns
        record["feedback_original_stamp_ns"] = feedback.original_stamp_ns
    return record


def status_snapshot(
    *,
    now_ns: int,
    last_cycle: tuple[NavCommand, TickResult] | None,
    state: str,
    reason: str,
    step: LocalizationStep | None,
    localization_hz: float,
    frames: int,
    fault: str | None,
    camera: str,
    cycles: int,
    late_max_ns: int,
    progress_m: float,
    length_m: float,
    reset: str | None,
    recording_drops: Mapping[str, int],
    imu: str = "off",
) -> StatusSnapshot:
    """The status line's snapshot (``state``/``reason``: from :func:`state_text` and
    :func:`state_reason`, ignored before the first cycle)."""
    command, tick = last_cycle if last_cycle is not None else (None, None)
    return StatusSnapshot(
        stamp_ns=now_ns,
        state=state if command is not None else "starting",
        reason=reason if command is not None else "no control cycle yet",
        selected=step.selection.selected if step is not None else None,
        valid=step.selection.trace.valid if step is not None else (),
        selection_status=step.selection.status.value if step is not None else "no frame",
        commanded=(command.v_m_s, command.omega_rad_s) if command else (0.0, 0.0),
        sent=(tick.v_m_s, tick.omega_rad_s) if tick else (0.0, 0.0),
        enabled=tick.enable if tick else False,
        localization_hz=localization_hz,
        frames=frames,
        fault=fault,
        camera=camera,
        cycles=cycles,
        late_max_ms=late_max_ns / 1e6,
        progress_m=progress_m,
        remaining_m=length_m - progress_m,
        reset=reset,
        recording_dropped=sum(recording_drops.values()),
        imu=imu,
    )


def run_summary(
    *,
    stop_reason: str | None,
    cycles: int,
    stats: NavigatorStats,
    trips: Iterable[str],
    control_error: str | None,
    camera: str,
    camera_failed: bool,
    lateness_ns: Iterable[int],
    latency_ns: Iterable[int],
    frames_skipped: int,
    recording_drops: Mapping[str, int],
    recording_error: str | None,
    imu: str = "off",
) -> RunSummary:
    """The run's summary (``trips``: the supervisor's latched trip reasons)."""
    faults = list(trips)
    return RunSummary(
        reason=stop_reason or "running",
        cycles=cycles,
        frames=stats.frames,
        selections=stats.selections,
        zero_commands=stats.zero_commands,
        states=dict(stats.states),
        faults=faults + ([control_error] if control_error else []),
        camera=camera,
        failed=bool(faults) or control_error is not None or camera_failed,
        lateness_ms=percentiles_ms(lateness_ns),
        localization_latency_ms=percentiles_ms(latency_ns),
        frames_skipped=frames_skipped,
        recording_drops=dict(recording_drops),
        recording_error=recording_error,
        imu=imu,
    )
