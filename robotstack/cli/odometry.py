"""``robotstack odometry``: a recorded CAN log of any profile → TUM odometry trajectory (and, with
``--wheels``, each wheel's distance and speed per sample); ``robotstack odometry calibrate``: the
radius and track multipliers fitted to a reference trajectory or from UMBmark runs.

Exit status: 0 when the output was written; 2 (one ``error:`` line) for bad input: a profile,
calibration or log that cannot be used, an output that exists (without ``--force``) or cannot be
written, a log without usable feedback, or more than ``--max-rejected-share`` of the samples
rejected by the plausibility gate. Nothing is written then.
"""

from __future__ import annotations

import contextlib
from array import array
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import click
import numpy as np

from robotstack.clock import ns_to_seconds, seconds_to_ns
from robotstack.drivers.joyunit.calibration import (
    Calibration,
    WheelTrack,
    calibration_toml,
    fit_to_reference,
    fit_umbmark,
    load_calibration,
)
from robotstack.drivers.joyunit.logs import (
    LogStats,
    check_log_path,
    no_feedback_error,
    odometry_samples,
)
from robotstack.drivers.joyunit.profile import DEFAULT_PROFILE, Profile, load_profile
from robotstack.errors import InputError
from robotstack.geometry import yaw_to_quaternion
from robotstack.outputs import atomic_output, atomic_outputs, check_output, check_outputs
from robotstack.tum import format_tum_line, read_tum

F = TypeVar("F", bound=Callable[..., Any])
WHEELS_HEADER = "stamp_s,left_distance_m,right_distance_m,left_speed_m_s,right_speed_m_s,accepted\n"
_MULTIPLIER = click.FloatRange(0.5, 1.5)


def calibration_options(func: F) -> F:
    """--calibration FILE and the single-multiplier flags (which override the file)."""
    options = [
        click.option(
            "--calibration",
            type=click.Path(dir_okay=False, path_type=Path),
            default=None,
            help="Calibration TOML (robotstack odometry calibrate --out).",
        ),
        click.option("--left-radius-multiplier", type=_MULTIPLIER, default=None),
        click.option("--right-radius-multiplier", type=_MULTIPLIER, default=None),
        click.option("--track-multiplier", type=_MULTIPLIER, default=None),
    ]
    for option in reversed(options):
        func = option(func)
    return func


def calibrated_profile(
    profile: Profile,
    calibration: Path | None,
    left_radius_multiplier: float | None,
    right_radius_multiplier: float | None,
    track_multiplier: float | None,
) -> Profile:
    """``profile`` with the calibration file's multipliers, then the flags' on top."""
    base = Calibration() if calibration is None else load_calibration(calibration)
    flags = Calibration(left_radius_multiplier, right_radius_multiplier, track_multiplier)
    return base.overridden(flags).apply(profile)


def load_profile_reporting(profile: str) -> Profile:
    """:func:`load_profile`, printing what loading warned about on stderr."""
    prof = load_profile(profile)
    for warning in prof.warnings:
        click.echo(f"warning: {warning}", err=True)
    return prof


def _log_options(func: F) -> F:
    options = [
        click.option(
            "--profile", default=DEFAULT_PROFILE, show_default=True, help="Name or TOML path."
        ),
        click.option(
            "--log",
            "log_file",
            type=click.Path(dir_okay=False, path_type=Path),
            default=None,
            help="CAN log (.log candump, .asc, .blf, .trc, .csv, .mf4).",
        ),
        click.option(
            "--log-channel",
            default=None,
            help="Use only frames of this log channel: a name in candump logs (can0), a number "
            "in ASC/BLF logs (0-based, as python-can reads them).",
        ),
        click.option("--force", is_flag=True, help="Replace existing output files."),
    ]
    for option in reversed(options):
        func = option(func)
    return func


@click.group(invoke_without_command=True)
@_log_options
@click.option("--interface", default=None, help="Accepted for symmetry; logs need no bus.")
@click.option("--channel", default=None, help="Accepted for symmetry; see --log-channel.")
@click.option("--bitrate", type=int, default=None, help="Accepted for symmetry.")
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=None)
@click.option(
    "--wheels",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Also write each wheel's distance (m) and speed (m/s) per sample to this CSV.",
)
@click.option(
    "--max-rejected-share",
    type=click.FloatRange(0.0, 1.0),
    default=0.05,
    show_default=True,
    help="Fail when the plausibility gate rejects more than this share of the samples.",
)
@calibration_options
@click.pass_context
def odometry(
    ctx: click.Context,
    *,
    profile: str,
    log_file: Path | None,
    log_channel: str | None,
    force: bool,
    interface: str | None,
    channel: str | None,
    bitrate: int | None,
    out: Path | None,
    wheels: Path | None,
    max_rejected_share: float,
    calibration: Path | None,
    left_radius_multiplier: float | None,
    right_radius_multiplier: float | None,
    track_multiplier: float | None,
) -> None:
    """Integrate the wheel feedback of a CAN log into a TUM trajectory (frame odom).

    \b
    Example:
      robotstack odometry --profile joyunit-x --log drive.log --out traj.tum
    """
    del interface, channel, bitrate  # offline: the bus options do not apply
    if ctx.invoked_subcommand is not None:
        return
    if log_file is None or out is None:
        raise click.UsageError("--log and --out are required (or use a subcommand)")
    prof = calibrated_profile(
        load_profile_reporting(profile),
        calibration,
        left_radius_multiplier,
        right_radius_multiplier,
        track_multiplier,
    )
    check_log_path(log_file)
    outputs = [out] if wheels is None else [out, wheels]
    if log_file.resolve() in {path.resolve() for path in outputs}:
        raise InputError("--log, --out and --wheels must name different files", source=str(out))
    check_outputs(outputs, force=force)
    stats = LogStats()
    with contextlib.ExitStack() as stack:
        staged = stack.enter_context(atomic_outputs(outputs, force=force))
        tum = stack.enter_context(staged[0].open("w", encoding="utf-8"))
        csv = None
        if wheels is not None:
            csv = stack.enter_context(staged[1].open("w", encoding="utf-8"))
            csv.write(WHEELS_HEADER)
        poses = 0
        last = None
        for sample in odometry_samples(log_file, prof, channel=log_channel, stats=stats):
            pose = sample.pose
            tum.write(
                format_tum_line(
                    sample.stamp_ns, (pose.x, pose.y, 0.0, *yaw_to_quaternion(pose.yaw))
                )
                + "\n"
            )
            if csv is not None:
                csv.write(
                    f"{sample.stamp_ns // 1_000_000_000}.{sample.stamp_ns % 1_000_000_000:09d},"
                    f"{sample.left_distance_m:.6f},{sample.right_distance_m:.6f},"
                    f"{sample.left_speed_m_s:.6f},{sample.right_speed_m_s:.6f},"
                    f"{int(sample.accepted)}\n"
                )
            poses += 1
            last = sample
        _report_channels(stats, prof, log_channel)
        if last is None:
            raise no_feedback_error(log_file, prof, log_channel)
        share = stats.rejected_share()
        if share > max_rejected_share:
            raise InputError(
                f"the plausibility gate rejected {stats.odometry.rejected_jumps} of {stats.used} "
                f"samples ({100 * share:.1f} % > {100 * max_rejected_share:.1f} %): is "
                f"feedback.max_plausible_speed_m_s ({prof.feedback.max_plausible_speed_m_s} m/s) "
                "right for this vehicle? Nothing was written",
                source=str(log_file),
            )
    skipped = ", ".join(f"{k} {v}" for k, v in sorted(stats.skipped.items())) or "none"
    end = last.pose
    click.echo(
        f"{poses} poses to {out} from {stats.used} of {stats.frames} frames; skipped: {skipped}; "
        f"odometry rejected {stats.odometry.rejected_jumps}, gaps {stats.odometry.rejected_gaps}; "
        f"end x {end.x:+.3f} m y {end.y:+.3f} m yaw {end.yaw:+.3f} rad",
        err=True,
    )


def _report_channels(stats: LogStats, profile: Profile, log_channel: str | None) -> None:
    feedback = stats.feedback_channels
    parts = [
        f"{name} {count} (feedback {feedback[name]})"
        for name, count in sorted(stats.channels.items())
    ]
    click.echo(f"channels: {', '.join(parts) or 'none'}", err=True)
    if log_channel is None and len(feedback) > 1:
        click.echo(
            f"warning: {profile.feedback.message.name} (0x{profile.feedback.message.frame_id:x}) "
            f"is on {len(feedback)} channels ({', '.join(sorted(feedback))}), all fed into one "
            "stream; choose one with --log-channel",
            err=True,
        )
    if stats.bad_lines:
        lines = ", ".join(str(n) for n in stats.bad_line_numbers)
        more = ", ..." if stats.bad_lines > len(stats.bad_line_numbers) else ""
        click.echo(
            f"warning: skipped {stats.bad_lines} lines that are not candump frames "
            f"(lines {lines}{more})",
            err=True,
        )


def _wheel_track(path: Path, profile: Profile, channel: str | None) -> tuple[WheelTrack, LogStats]:
    """Per-interval wheel travel of a log at multipliers 1."""
    nominal = profile.with_calibration(
        left_radius_multiplier=1.0, right_radius_multiplier=1.0, track_multiplier=1.0
    )
    stats = LogStats()
    stamps = array("q")
    left = array("d")
    right = array("d")
    for sample in odometry_samples(path, nominal, channel=channel, stats=stats):
        stamps.append(sample.stamp_ns)
        left.append(sample.left_distance_m)
        right.append(sample.right_distance_m)
    _report_channels(stats, profile, channel)
    if len(stamps) < 2:
        raise no_feedback_error(path, profile, channel)
    track = WheelTrack(
        np.frombuffer(stamps, dtype=np.int64),
        np.diff(np.frombuffer(left, dtype=np.float64)),
        np.diff(np.frombuffer(right, dtype=np.float64)),
    )
    return track, stats


def _end_point(text: str) -> tuple[float, float]:
    try:
        x_text, y_text = text.split(",")
        return float(x_text), float(y_text)
    except ValueError:
        raise click.BadParameter(f"expected X,Y in metres, got {text!r}") from None


@odometry.command()
@_log_options
@click.option(
    "--reference",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Reference trajectory (TUM) in the log's time base, any frame.",
)
@click.option("--from", "start_s", type=float, default=None, help="Fit from this stamp (s).")
@click.option("--to", "end_s", type=float, default=None, help="Fit up to this stamp (s).")
@click.option("--umbmark", is_flag=True, help="Fit from UMBmark end positions instead.")
@click.option(
    "--side",
    "side_m",
    type=click.FloatRange(min=0.5),
    default=4.0,
    show_default=True,
    help="UMBmark square side (m).",
)
@click.option("--cw", multiple=True, help="UMBmark clockwise run end X,Y (m); repeat per run.")
@click.option("--ccw", multiple=True, help="UMBmark counter-clockwise run end X,Y (m).")
@click.option("--out", required=True, type=click.Path(dir_okay=False, path_type=Path))
def calibrate(
    *,
    profile: str,
    log_file: Path | None,
    log_channel: str | None,
    force: bool,
    reference: Path | None,
    start_s: float | None,
    end_s: float | None,
    umbmark: bool,
    side_m: float,
    cw: tuple[str, ...],
    ccw: tuple[str, ...],
    out: Path,
) -> None:
    """Fit the left/right radius and track multipliers and write a calibration TOML.

    \b
    Example:
      robotstack odometry calibrate --log drive.log --reference ref.tum --out cal.toml
    """
    prof = load_profile_reporting(profile)
    geometry = prof.geometry
    current = (
        geometry.left_radius_multiplier,
        geometry.right_radius_multiplier,
        geometry.track_multiplier,
    )
    if umbmark:
        if log_file is not None or reference is not None:
            raise click.UsageError("--umbmark takes --side, --cw and --ccw, not a log")
        fit = fit_umbmark(
            side_m, geometry.track_m, [_end_point(t) for t in cw], [_end_point(t) for t in ccw]
        )
        values = (
            current[0] * fit.ratios[0],
            current[1] * fit.ratios[1],
            current[2] * fit.ratios[2],
        )
        check_output(out, force=force)
        click.echo(
            f"UMBmark: right/left travel {fit.ratios[1] / fit.ratios[0]:.5f}, track x "
            f"{fit.ratios[2]:.5f}; mean ends cw {_xy(fit.measured_cw)} "
            f"ccw {_xy(fit.measured_ccw)}, model {_xy(fit.predicted_cw)} "
            f"{_xy(fit.predicted_ccw)} m",
            err=True,
        )
        method = "umbmark"
    else:
        if log_file is None or reference is None:
            raise click.UsageError("--log and --reference are required (or --umbmark)")
        check_log_path(log_file)
        ref = read_tum(reference)
        check_output(out, force=force)
        wheels, _ = _wheel_track(log_file, prof, log_channel)
        result = fit_to_reference(
            wheels,
            ref,
            track_m=geometry.track_width_m,
            start_ns=None if start_s is None else seconds_to_ns(start_s),
            end_ns=None if end_s is None else seconds_to_ns(end_s),
            initial=current,
        )
        values = result.multipliers
        click.echo(
            f"fit over {ns_to_seconds(result.start_ns):.3f}..{ns_to_seconds(result.end_ns):.3f} s, "
            f"{result.distance_m:.1f} m, {result.matched} reference poses: position residual "
            f"RMS {result.rms_before_m:.3f} m before, {result.rms_after_m:.3f} m after "
            f"(max {result.max_after_m:.3f} m)",
            err=True,
        )
        method = "reference"
    click.echo(
        f"left_radius_multiplier {values[0]:.6f}, right_radius_multiplier {values[1]:.6f}, "
        f"track_multiplier {values[2]:.6f} to {out}",
        err=True,
    )
    with atomic_output(out, force=force) as temporary:
        temporary.write_text(calibration_toml(values, method=method, profile=prof.name))


def _xy(point: tuple[float, float]) -> str:
    return f"({point[0]:+.3f}, {point[1]:+.3f})"
