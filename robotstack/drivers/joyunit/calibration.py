"""Odometry calibration: the left/right wheel radius multipliers and the track multiplier (as in
ros2_control's diff_drive_controller), fitted to a reference trajectory or from UMBmark runs, and
the calibration file that carries them.

Calibration file (TOML)::

    [calibration]
    left_radius_multiplier = 1.0121
    right_radius_multiplier = 1.0063
    track_multiplier = 1.031
    method = "reference"          # what produced it (informational)
    profile = "my-car"            # the profile it was fitted for (informational)

Multipliers are relative to the profile's nominal ``wheel_radius_m`` and ``track_width_m`` and
lie in [0.5, 1.5]; a file may leave any of them out (the profile's value stays).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from robotstack.config import ConfigView, load_toml
from robotstack.drivers.joyunit.profile import Profile
from robotstack.errors import InputError
from robotstack.evaluation import fit_rigid
from robotstack.tum import Trajectory

MULTIPLIER_KEYS = ("left_radius_multiplier", "right_radius_multiplier", "track_multiplier")
MULTIPLIER_RANGE = (0.5, 1.5)
#: Shares of the reference poses (in time order) fitted one after the other.
CONTINUATION_SPANS = (0.05, 0.1, 0.2, 0.4, 0.7, 1.0)


@dataclass(frozen=True)
class Calibration:
    """Multipliers (None: keep the profile's)."""

    left_radius_multiplier: float | None = None
    right_radius_multiplier: float | None = None
    track_multiplier: float | None = None

    def apply(self, profile: Profile) -> Profile:
        """``profile`` with these multipliers."""
        return profile.with_calibration(
            left_radius_multiplier=self.left_radius_multiplier,
            right_radius_multiplier=self.right_radius_multiplier,
            track_multiplier=self.track_multiplier,
        )

    def overridden(self, other: Calibration) -> Calibration:
        """These multipliers with those ``other`` sets replacing them."""
        return Calibration(
            *(
                theirs if theirs is not None else mine
                for mine, theirs in zip(self.values(), other.values(), strict=True)
            )
        )

    def values(self) -> tuple[float | None, float | None, float | None]:
        """(left radius, right radius, track) multipliers."""
        return (self.left_radius_multiplier, self.right_radius_multiplier, self.track_multiplier)


def load_calibration(path: str | Path) -> Calibration:
    """Read a calibration file; :class:`ConfigError` names the file and key of any problem."""
    root = ConfigView(load_toml(path), source=str(path))
    root.check_known({"calibration"})
    table = root.table("calibration", required=True)
    table.check_known({*MULTIPLIER_KEYS, "method", "profile", "fit"})
    low, high = MULTIPLIER_RANGE
    values = [
        table.get_float(key, min=low, max=high) if key in table.data else None
        for key in MULTIPLIER_KEYS
    ]
    return Calibration(*values)


def calibration_toml(values: tuple[float, float, float], *, method: str, profile: str) -> str:
    """The text of a calibration file holding all three multipliers."""
    lines = ["[calibration]"]
    lines += [f"{key} = {value:.6f}" for key, value in zip(MULTIPLIER_KEYS, values, strict=True)]
    # A JSON string is a TOML basic string.
    lines += [f"method = {json.dumps(method)}", f"profile = {json.dumps(profile)}"]
    return "\n".join(lines) + "\n"


# -- dead reckoning of wheel distances, vectorized ----------------------------------------------


def dead_reckon(
    left_m: NDArray[np.float64], right_m: NDArray[np.float64], track_m: float
) -> NDArray[np.float64]:
    """(N + 1, 3) poses (x, y, yaw) from the origin over N intervals of left/right wheel travel
    (m): each interval an exact arc, as :class:`~robotstack.drivers.joyunit.WheelOdometry`."""
    ds = 0.5 * (left_m + right_m)
    dtheta = (right_m - left_m) / track_m
    yaw = np.concatenate([[0.0], np.cumsum(dtheta)])
    start, end = yaw[:-1], yaw[1:]
    small = np.abs(dtheta) < 1e-6
    safe = np.where(small, 1.0, dtheta)
    arc_x = np.where(
        small, ds * np.cos(start + 0.5 * dtheta), ds / safe * (np.sin(end) - np.sin(start))
    )
    arc_y = np.where(
        small, ds * np.sin(start + 0.5 * dtheta), -ds / safe * (np.cos(end) - np.cos(start))
    )
    x = np.concatenate([[0.0], np.cumsum(arc_x)])
    y = np.concatenate([[0.0], np.cumsum(arc_y)])
    return np.column_stack([x, y, yaw])


# -- fit to a reference trajectory -----------------------------------------------------------


@dataclass(frozen=True)
class WheelTrack:
    """Per-sample wheel travel of a log with multipliers 1: ``stamps_ns`` (N + 1,), ``left_m``
    and ``right_m`` (N,) the distance of each interval (0 where odometry rejected it)."""

    stamps_ns: NDArray[np.int64]
    left_m: NDArray[np.float64]
    right_m: NDArray[np.float64]

    def between(self, start_ns: int, end_ns: int) -> WheelTrack:
        """The samples within [start_ns, end_ns]."""
        inside = np.flatnonzero((self.stamps_ns >= start_ns) & (self.stamps_ns <= end_ns))
        if len(inside) < 2:
            raise InputError("fewer than two wheel samples in the chosen interval")
        first, last = int(inside[0]), int(inside[-1])
        return WheelTrack(
            self.stamps_ns[first : last + 1],
            self.left_m[first:last],
            self.right_m[first:last],
        )


@dataclass(frozen=True)
class ReferenceFit:
    """A calibration fitted to a reference: the multipliers, the RMS and largest position
    residual (m) after the best rigid alignment before and after calibration, the matched
    reference poses, the interval (ns, log clock) and the distance driven in it (m)."""

    multipliers: tuple[float, float, float]
    rms_before_m: float
    rms_after_m: float
    max_after_m: float
    matched: int
    start_ns: int
    end_ns: int
    distance_m: float


def _aligned_residuals(
    poses: NDArray[np.float64],
    stamps_ns: NDArray[np.int64],
    ref_stamps: NDArray[np.int64],
    ref_xyz: NDArray[np.float64],
) -> NDArray[np.float64]:
    t = (stamps_ns - stamps_ns[0]).astype(np.float64)
    tr = (ref_stamps - stamps_ns[0]).astype(np.float64)
    odo = np.column_stack(
        [np.interp(tr, t, poses[:, 0]), np.interp(tr, t, poses[:, 1]), np.zeros(len(tr))]
    )
    rotation, translation = fit_rigid(ref_xyz, odo)
    residual: NDArray[np.float64] = (ref_xyz @ rotation.T + translation - odo).ravel()
    return residual


def fit_to_reference(
    wheels: WheelTrack,
    reference: Trajectory,
    *,
    track_m: float,
    start_ns: int | None = None,
    end_ns: int | None = None,
    initial: tuple[float, float, float] = (1.0, 1.0, 1.0),
) -> ReferenceFit:
    """Fit (left radius, right radius, track) multipliers so that dead reckoning of ``wheels``
    matches ``reference`` positions best after a rigid alignment (the reference may be in any
    frame and cover part of the log; it must share the log's time base). ``wheels`` carries
    distances at multipliers 1 and ``track_m`` is the nominal track."""
    low = max(int(wheels.stamps_ns[0]), int(reference.stamps_ns[0]))
    high = min(int(wheels.stamps_ns[-1]), int(reference.stamps_ns[-1]))
    if start_ns is not None:
        low = max(low, start_ns)
    if end_ns is not None:
        high = min(high, end_ns)
    if high <= low:
        raise InputError(
            "the reference does not overlap the log in the chosen interval "
            f"(log {wheels.stamps_ns[0] / 1e9:.3f}..{wheels.stamps_ns[-1] / 1e9:.3f} s, "
            f"reference {reference.stamps_ns[0] / 1e9:.3f}..{reference.stamps_ns[-1] / 1e9:.3f} s)"
        )
    part = wheels.between(low, high)
    keep = (reference.stamps_ns >= part.stamps_ns[0]) & (reference.stamps_ns <= part.stamps_ns[-1])
    ref_stamps = reference.stamps_ns[keep]
    ref_xyz = reference.positions()[keep]
    if len(ref_stamps) < 3:
        raise InputError(f"only {len(ref_stamps)} reference poses in the chosen interval (need 3)")
    span = float(np.ptp(ref_xyz, axis=0).max())
    if span < 1.0:
        raise InputError(f"the reference moves only {span:.2f} m in the chosen interval")

    def residuals(k: NDArray[np.float64], count: int) -> NDArray[np.float64]:
        poses = dead_reckon(k[0] * part.left_m, k[1] * part.right_m, k[2] * track_m)
        return _aligned_residuals(poses, part.stamps_ns, ref_stamps[:count], ref_xyz[:count])

    low_k, high_k = MULTIPLIER_RANGE
    k = np.clip(np.asarray(initial, dtype=np.float64), low_k, high_k)
    before = residuals(k, len(ref_stamps))
    # Continuation over growing spans: heading drift over a long span makes the cost
    # non-convex far from the answer, a short span's fit starts the next one near it.
    for fraction in CONTINUATION_SPANS:
        count = max(3, round(fraction * len(ref_stamps)))
        result = least_squares(residuals, k, args=(count,), bounds=(low_k, high_k), x_scale=0.01)
        k = result.x
    after = result.fun.reshape(-1, 3)
    distance = float(np.sum(np.abs(0.5 * (k[0] * part.left_m + k[1] * part.right_m))))
    return ReferenceFit(
        multipliers=(float(k[0]), float(k[1]), float(k[2])),
        rms_before_m=float(np.sqrt(np.mean(np.sum(before.reshape(-1, 3) ** 2, axis=1)))),
        rms_after_m=float(np.sqrt(np.mean(np.sum(after**2, axis=1)))),
        max_after_m=float(np.sqrt(np.sum(after**2, axis=1)).max()),
        matched=len(ref_stamps),
        start_ns=int(part.stamps_ns[0]),
        end_ns=int(part.stamps_ns[-1]),
        distance_m=distance,
    )


# -- UMBmark -------------------------------------------------------------------------------------


def umbmark_end_position(
    side_m: float,
    track_m: float,
    *,
    clockwise: bool,
    true_scale: tuple[float, float, float],
) -> tuple[float, float]:
    """Where a chair really ends (x forward, y left of its start pose, m) after a UMBmark square
    its odometry believes closed: four legs of ``side_m`` each followed by a 90 degree turn on
    the spot (right when ``clockwise``). ``true_scale`` is (left travel, right travel, track) of
    the truth relative to what odometry assumes; ``track_m`` is the assumed track."""
    a_left, a_right, c_track = true_scale
    turn = -math.pi / 2 if clockwise else math.pi / 2
    believed = np.array([(side_m, side_m), (-turn * track_m / 2, turn * track_m / 2)] * 4)
    poses = dead_reckon(a_left * believed[:, 0], a_right * believed[:, 1], c_track * track_m)
    return float(poses[-1, 0]), float(poses[-1, 1])


@dataclass(frozen=True)
class UmbmarkFit:
    """UMBmark result: the true/assumed ratios (left travel, right travel, track) with the mean
    of the two travels kept at 1 (a closed square cannot see a common scale; calibrate that on a
    measured straight line), and the end positions they predict against the measured means."""

    ratios: tuple[float, float, float]
    predicted_cw: tuple[float, float]
    predicted_ccw: tuple[float, float]
    measured_cw: tuple[float, float]
    measured_ccw: tuple[float, float]


def fit_umbmark(
    side_m: float,
    track_m: float,
    clockwise_ends: list[tuple[float, float]],
    counterclockwise_ends: list[tuple[float, float]],
) -> UmbmarkFit:
    """Borenstein's UMBmark: from the measured end positions (x forward, y left of the start pose,
    m) of squares driven clockwise and counter-clockwise, the wheel travel ratio and the track
    ratio (the model of Borenstein and Feng's type A and B errors, fitted by least squares to the
    mean end position of each direction rather than their closed-form small-angle solution)."""
    if not clockwise_ends or not counterclockwise_ends:
        raise InputError("UMBmark needs at least one clockwise and one counter-clockwise run")
    cw = np.mean(np.asarray(clockwise_ends, dtype=np.float64), axis=0)
    ccw = np.mean(np.asarray(counterclockwise_ends, dtype=np.float64), axis=0)

    def ratios(p: NDArray[np.float64]) -> tuple[float, float, float]:
        diameter_ratio = float(p[0])  # right over left travel
        return (
            2.0 / (1.0 + diameter_ratio),
            2.0 * diameter_ratio / (1.0 + diameter_ratio),
            float(p[1]),
        )

    def residuals(p: NDArray[np.float64]) -> NDArray[np.float64]:
        r = ratios(p)
        ends = [
            umbmark_end_position(side_m, track_m, clockwise=d, true_scale=r) for d in (True, False)
        ]
        return np.concatenate([np.subtract(ends[0], cw), np.subtract(ends[1], ccw)])

    result = least_squares(residuals, np.array([1.0, 1.0]), bounds=([0.8, 0.5], [1.25, 1.5]))
    r = ratios(result.x)
    return UmbmarkFit(
        ratios=r,
        predicted_cw=umbmark_end_position(side_m, track_m, clockwise=True, true_scale=r),
        predicted_ccw=umbmark_end_position(side_m, track_m, clockwise=False, true_scale=r),
        measured_cw=(float(cw[0]), float(cw[1])),
        measured_ccw=(float(ccw[0]), float(ccw[1])),
    )
