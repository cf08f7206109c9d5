"""Realistic pose streams for the selector: what real localizers deliver, as TUM trajectories.

A drive is a ground-truth path (speed and turn rate changing every few seconds, with stops),
wheel odometry at its own rate with scale errors and stamp jitter, dead-reckoned in its own
``odom`` frame, and several map localizers, each with:

- its own frame rate and stamp jitter, and a clock offset (its stamps are off by a constant);
- dropped frames (late frames: the newest pose is a frame period older than expected);
- LOST stretches (no pose at all, as a TUM file omits them);
- relocalization jumps: after some LOST stretches the map comes back with an offset that
  persists for a while, then snaps back;
- a late start (its first pose some seconds into the drive);
- optionally one map wrong from its first pose (a constant offset for the whole drive).

Frames: truth and maps share one aligned ``map`` frame; odometry has its own. Every draw comes
from one seeded generator, so a seed and a :class:`StreamSpec` give the same drive.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from robotstack.geometry import Pose2D
from robotstack.tum import Trajectory

#: Rate (Hz) at which the ground-truth path is integrated and written.
TRUTH_RATE_HZ = 100.0


@dataclass(frozen=True, slots=True)
class StreamSpec:
    """What to draw. Durations in s, rates in Hz, distances in m, angles in rad.

    Per map, the rate is drawn from ``map_rate_hz``; LOST stretches start as a Poisson process
    of ``lost_per_min`` per minute and last ``lost_mean_s`` on average (exponential, at least
    ``lost_min_s``); a share ``jump_share`` of them end in a relocalization jump of up to
    ``jump_max_m`` that lasts ``jump_s``; a share ``late_start_share`` of the maps starts up to
    ``late_start_max_s`` late; ``drop_share`` of the frames are dropped.
    """

    duration_s: tuple[float, float] = (60.0, 300.0)
    maps: tuple[int, int] = (3, 6)
    odom_rate_hz: float = 20.0
    odom_jitter_s: float = 0.002
    odom_scale_sigma: float = 0.01
    map_rate_hz: tuple[float, float] = (8.0, 15.0)
    map_jitter_s: float = 0.005
    clock_offset_max_s: float = 0.03
    map_sigma_m: float = 0.01
    map_sigma_rad: float = 0.004
    drop_share: float = 0.05
    lost_per_min: float = 3.0
    lost_mean_s: float = 1.5
    lost_min_s: float = 0.3
    jump_share: float = 0.3
    jump_max_m: float = 3.0
    jump_s: tuple[float, float] = (2.0, 10.0)
    late_start_share: float = 0.5
    late_start_max_s: float = 8.0
    wrong_map: bool = True
    wrong_offset_m: tuple[float, float] = (1.0, 15.0)


@dataclass(frozen=True)
class MapStream:
    """One map localizer's output and what was done to it: LOST stretches and jumps as
    ``(start_s, end_s)`` from the drive's start, ``wrong_offset_m`` for a map wrong throughout."""

    trajectory: Trajectory
    rate_hz: float
    clock_offset_s: float
    start_s: float
    lost: list[tuple[float, float]] = field(default_factory=list)
    jumps: list[tuple[float, float]] = field(default_factory=list)
    wrong_offset_m: float = 0.0


@dataclass(frozen=True)
class Drive:
    """One drive: ground truth (map frame), odometry (odom frame), maps by name."""

    seed: int
    start_ns: int
    truth: Trajectory
    odometry: Trajectory
    maps: dict[str, MapStream]

    def map_trajectories(self) -> dict[str, Trajectory]:
        """The maps' trajectories by name, in order."""
        return {name: stream.trajectory for name, stream in self.maps.items()}


def _truth_path(
    rng: np.random.Generator, duration_s: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Times (s) and poses ``(N, 3)`` of x, y, yaw: segments of 2 to 12 s at a constant speed
    (a fifth of them standing still) and turn rate."""
    dt = 1.0 / TRUTH_RATE_HZ
    times = np.arange(0.0, duration_s + dt / 2, dt)
    speed = np.zeros_like(times)
    turn = np.zeros_like(times)
    t = 0.0
    while t < duration_s:
        length = rng.uniform(2.0, 12.0)
        moving = rng.random() > 0.2
        segment = (times >= t) & (times < t + length)
        speed[segment] = rng.uniform(0.3, 1.0) if moving else 0.0
        turn[segment] = rng.uniform(-0.5, 0.5) if moving else 0.0
        t += length
    yaw = np.concatenate([[rng.uniform(-math.pi, math.pi)], turn[:-1] * dt]).cumsum()
    x = np.concatenate([[0.0], (speed[:-1] * np.cos(yaw[:-1])) * dt]).cumsum()
    y = np.concatenate([[0.0], (speed[:-1] * np.sin(yaw[:-1])) * dt]).cumsum()
    return times, np.column_stack([x, y, yaw])


def _sample(
    times: NDArray[np.float64], poses: NDArray[np.float64], at: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Poses linearly interpolated at ``at`` (s), yaw unwrapped."""
    return np.column_stack([np.interp(at, times, poses[:, k]) for k in range(3)])


def _stamps(
    rng: np.random.Generator, start: float, end: float, rate: float, jitter: float
) -> NDArray[np.float64]:
    """Stamps (s) at ``rate`` from ``start`` to ``end`` with Gaussian jitter, strictly
    increasing."""
    nominal = np.arange(start, end, 1.0 / rate)
    stamps = nominal + rng.normal(0.0, jitter, nominal.size)
    stamps = np.clip(stamps, start, end)
    return np.unique(np.round(stamps, 9))


def _odometry(
    rng: np.random.Generator,
    spec: StreamSpec,
    times: NDArray[np.float64],
    truth: NDArray[np.float64],
) -> tuple[NDArray[np.float64], list[Pose2D]]:
    """Odometry stamps (s) and poses in its own frame: the truth's body-frame increments with
    scale errors and noise, dead-reckoned from the origin."""
    stamps = _stamps(rng, 0.0, times[-1], spec.odom_rate_hz, spec.odom_jitter_s)
    at = _sample(times, truth, stamps)
    scale_d = 1.0 + rng.normal(0.0, spec.odom_scale_sigma)
    scale_r = 1.0 + rng.normal(0.0, spec.odom_scale_sigma)
    pose = Pose2D.identity()
    poses = [pose]
    for k in range(1, len(stamps)):
        step = Pose2D(*at[k]).relative_to(Pose2D(*at[k - 1]))
        noisy = Pose2D(
            step.x * scale_d + rng.normal(0.0, 0.0005),
            step.y * scale_d,
            step.yaw * scale_r + rng.normal(0.0, 0.0003),
        )
        pose = pose @ noisy
        poses.append(pose)
    return stamps, poses


def _stretches(
    rng: np.random.Generator, spec: StreamSpec, start: float, end: float
) -> list[tuple[float, float]]:
    """LOST stretches ``(start_s, end_s)`` within ``[start, end]``."""
    stretches: list[tuple[float, float]] = []
    t = start
    rate_per_s = spec.lost_per_min / 60.0
    while rate_per_s > 0:
        t += rng.exponential(1.0 / rate_per_s)
        if t >= end:
            break
        length = max(rng.exponential(spec.lost_mean_s), spec.lost_min_s)
        stretches.append((t, min(t + length, end)))
        t += length
    return stretches


def _map_stream(
    rng: np.random.Generator,
    spec: StreamSpec,
    *,
    times: NDArray[np.float64],
    truth: NDArray[np.float64],
    start_ns: int,
    wrong: bool,
) -> MapStream:
    """One map localizer's output over the drive."""
    end = float(times[-1])
    rate = rng.uniform(*spec.map_rate_hz)
    start = rng.uniform(0.0, spec.late_start_max_s) if rng.random() < spec.late_start_share else 0.0
    offset = rng.uniform(-spec.clock_offset_max_s, spec.clock_offset_max_s)
    stamps = _stamps(rng, start, end, rate, spec.map_jitter_s)
    stamps = stamps[rng.random(stamps.size) >= spec.drop_share]
    lost = _stretches(rng, spec, start, end)
    for a, b in lost:
        stamps = stamps[(stamps < a) | (stamps >= b)]
    jumps: list[tuple[float, float, Pose2D]] = []
    for _, b in lost:
        if rng.random() < spec.jump_share:
            size = rng.uniform(0.3, spec.jump_max_m)
            angle = rng.uniform(-math.pi, math.pi)
            error = Pose2D(size * math.cos(angle), size * math.sin(angle), rng.normal(0.0, 0.1))
            jumps.append((b, b + rng.uniform(*spec.jump_s), error))
    wrong_m = rng.uniform(*spec.wrong_offset_m) if wrong else 0.0
    wrong_angle = rng.uniform(-math.pi, math.pi)
    wrong_error = Pose2D(wrong_m * math.cos(wrong_angle), wrong_m * math.sin(wrong_angle), 0.0)
    # A clock offset: the pose stamped s is the truth at s - offset.
    at = _sample(times, truth, np.clip(stamps - offset, 0.0, end))
    poses = []
    for s, (x, y, yaw) in zip(stamps, at, strict=True):
        pose = Pose2D(x, y, yaw)
        for a, b, error in jumps:
            if a <= s < b:
                pose = error @ pose
        if wrong:
            pose = wrong_error @ pose
        noise = Pose2D(
            rng.normal(0.0, spec.map_sigma_m),
            rng.normal(0.0, spec.map_sigma_m),
            rng.normal(0.0, spec.map_sigma_rad),
        )
        poses.append(Pose2D(pose.x + noise.x, pose.y + noise.y, pose.yaw + noise.yaw))
    stamps_ns = [start_ns + round(s * 1e9) for s in stamps]
    return MapStream(
        Trajectory.from_poses2d(stamps_ns, poses),
        rate_hz=rate,
        clock_offset_s=offset,
        start_s=start,
        lost=lost,
        jumps=[(a, b) for a, b, _ in jumps],
        wrong_offset_m=wrong_m,
    )


def generate_drive(seed: int, spec: StreamSpec | None = None, *, start_s: float = 1000.0) -> Drive:
    """One drive drawn from ``spec`` with ``seed``; stamps start at ``start_s`` (s). Maps are
    named ``m1``, ``m2``, ...; with ``spec.wrong_map`` one of them, at random, is wrong
    throughout."""
    spec = spec if spec is not None else StreamSpec()
    rng = np.random.default_rng(seed)
    start_ns = round(start_s * 1e9)
    duration = rng.uniform(*spec.duration_s)
    times, truth = _truth_path(rng, duration)
    odom_stamps, odom_poses = _odometry(rng, spec, times, truth)
    count = int(rng.integers(spec.maps[0], spec.maps[1] + 1))
    wrong = int(rng.integers(count)) if spec.wrong_map else -1
    maps = {
        f"m{k + 1}": _map_stream(
            rng, spec, times=times, truth=truth, start_ns=start_ns, wrong=k == wrong
        )
        for k in range(count)
    }
    truth_ns = [start_ns + round(t * 1e9) for t in times]
    return Drive(
        seed,
        start_ns,
        Trajectory.from_poses2d(truth_ns, [Pose2D(*p) for p in truth]),
        Trajectory.from_poses2d([start_ns + round(s * 1e9) for s in odom_stamps], odom_poses),
        maps,
    )
