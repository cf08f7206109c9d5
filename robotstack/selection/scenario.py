"""A synthetic scenario of the paper's situation: four maps localize a robot on a ~50 m loop, each
suffering error bursts in different segments, and wheel odometry drifts.

Frames: ground truth and all maps share one aligned ``map`` frame (as the paper's maps of one
environment do); odometry starts at the origin of its own ``odom`` frame. Steps are camera frames
at ``rate_hz``; map estimates are stamped at the steps, odometry at ``odom_rate_hz`` with a phase
offset, so step forming must interpolate it. The burst kinds:

- ``jump``: a rigid offset appears at one step and persists, so after w steps the map's relative
  motion matches odometry again while its absolute pose is still wrong (the paper's trap);
  it snaps back at the burst's end.
- ``drift``: the map's heading drifts at a constant rate about the point where the drift began,
  then the map relocalizes (snaps back).
- ``noise``: large pose jitter.
- ``lost``: the localizer reports LOST.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from robotstack.clock import seconds_to_ns
from robotstack.estimate import ODOM_FRAME, PoseEstimate, Status
from robotstack.geometry import Pose2D
from robotstack.selection.steps import EstimateBuffer
from robotstack.tum import Trajectory

MAP_NAMES = ("map1", "map2", "map3", "map4")
ODOM_SOURCE = "wheel-odometry"

#: Loop geometry (m): straights along x and y joined by quarter circles, ~50.6 m perimeter.
LOOP_LENGTH_X_M = 12.0
LOOP_LENGTH_Y_M = 7.0
LOOP_RADIUS_M = 2.0

#: Normal map jitter (one sigma): position (m) and yaw (rad), per pose.
MAP_SIGMA_XY_M = 0.01
MAP_SIGMA_YAW_RAD = 0.003
#: Odometry: scale errors on distance and turn, and per-sample noise.
ODOM_DISTANCE_SCALE = 1.015
ODOM_TURN_SCALE = 0.99
ODOM_SIGMA_DIST_M = 0.0005
ODOM_SIGMA_YAW_RAD = 0.0003


@dataclass(frozen=True, slots=True)
class Burst:
    """An error segment of one map over steps ``[start_step, end_step)``."""

    map_name: str
    kind: str
    start_step: int
    end_step: int
    detail: str


#: Bursts in moving steps (after the lead-in); different maps fail in different segments.
DEFAULT_BURSTS = (
    Burst("map2", "jump", 150, 420, "offset 0.9 m, -0.6 m, 0.15 rad that persists"),
    Burst("map3", "drift", 300, 450, "heading drift 0.01 rad per step, then relocalizes"),
    Burst("map4", "noise", 520, 600, "jitter 0.3 m, 0.1 rad"),
    Burst("map1", "jump", 620, 800, "offset -0.7 m, 0.5 m, -0.1 rad that persists"),
    Burst("map4", "lost", 800, 830, "localizer reports LOST"),
)


@dataclass(frozen=True)
class Scenario:
    """Generated streams: step stamps (ns), ground truth at the steps, odometry estimates, map
    estimates per map (one per step), and the bursts (in absolute step indices)."""

    stamps_ns: list[int]
    truth: list[Pose2D] = field(repr=False)
    odom: list[PoseEstimate] = field(repr=False)
    maps: dict[str, list[PoseEstimate]] = field(repr=False)
    bursts: tuple[Burst, ...]

    def truth_trajectory(self) -> Trajectory:
        """Ground truth at the steps (frame ``map``)."""
        return Trajectory.from_poses2d(self.stamps_ns, self.truth)

    def buffers(self) -> tuple[EstimateBuffer, dict[str, EstimateBuffer], EstimateBuffer]:
        """(odometry, maps by name, ground truth) as :class:`EstimateBuffer` streams."""
        truth = EstimateBuffer(
            "truth",
            (
                PoseEstimate(s, "truth", "map", Status.OK, p)
                for s, p in zip(self.stamps_ns, self.truth, strict=True)
            ),
        )
        maps = {name: EstimateBuffer(name, estimates) for name, estimates in self.maps.items()}
        return EstimateBuffer(ODOM_SOURCE, self.odom), maps, truth


def loop_pose(s_m: float) -> Pose2D:
    """Pose at arc length ``s_m`` (m, wrapped to one lap) on the loop, starting at the origin
    heading +x and turning left."""
    r = LOOP_RADIUS_M
    arc = 0.5 * math.pi * r
    s = s_m % loop_length_m()
    x = y = yaw = 0.0
    for side in range(4):
        straight = LOOP_LENGTH_X_M if side % 2 == 0 else LOOP_LENGTH_Y_M
        if s <= straight:
            return Pose2D(x + s * math.cos(yaw), y + s * math.sin(yaw), yaw)
        x, y, s = x + straight * math.cos(yaw), y + straight * math.sin(yaw), s - straight
        cx, cy = x - r * math.sin(yaw), y + r * math.cos(yaw)
        phi = min(s, arc) / r
        if s <= arc:
            return Pose2D(cx + r * math.sin(yaw + phi), cy - r * math.cos(yaw + phi), yaw + phi)
        yaw += 0.5 * math.pi
        x, y, s = cx + r * math.sin(yaw), cy - r * math.cos(yaw), s - arc
    return Pose2D(x, y, yaw)


def loop_length_m() -> float:
    """Perimeter (m) of the loop."""
    return 2.0 * (LOOP_LENGTH_X_M + LOOP_LENGTH_Y_M) + 2.0 * math.pi * LOOP_RADIUS_M


def _rotation_about(pivot: Pose2D, angle_rad: float) -> Pose2D:
    """The rigid transform rotating the plane by ``angle_rad`` about ``pivot``'s position."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return Pose2D(
        pivot.x - (c * pivot.x - s * pivot.y), pivot.y - (s * pivot.x + c * pivot.y), angle_rad
    )


def generate(
    seed: int = 0,
    *,
    laps: float = 2.0,
    speed_m_s: float = 1.0,
    rate_hz: float = 10.0,
    odom_rate_hz: float = 50.0,
    lead_in_steps: int = 100,
    bursts: tuple[Burst, ...] = DEFAULT_BURSTS,
) -> Scenario:
    """Generate a scenario. The robot stands still for ``lead_in_steps`` steps (so a selector
    with w <= that is warmed up when it starts), then drives ``laps`` loops at ``speed_m_s``.
    Burst steps count from the end of the lead-in. Deterministic for a given ``seed``."""
    rng = np.random.default_rng(seed)
    step_s = 1.0 / rate_hz
    lead_in_s = lead_in_steps * step_s
    drive_s = laps * loop_length_m() / speed_m_s
    n_steps = lead_in_steps + math.floor(drive_s * rate_hz) + 1

    def truth_at(t_s: float) -> Pose2D:
        return loop_pose(speed_m_s * min(max(t_s - lead_in_s, 0.0), drive_s))

    stamps = [seconds_to_ns(1.0 + k * step_s) for k in range(n_steps)]
    truth = [truth_at(k * step_s) for k in range(n_steps)]
    shifted = tuple(
        Burst(
            b.map_name, b.kind, b.start_step + lead_in_steps, b.end_step + lead_in_steps, b.detail
        )
        for b in bursts
    )
    maps = {name: _map_stream(name, stamps, truth, shifted, rng) for name in MAP_NAMES}
    odom = _odometry(truth_at, n_steps * step_s, odom_rate_hz, rng)
    return Scenario(stamps, truth, odom, maps, shifted)


def _map_stream(
    name: str,
    stamps: list[int],
    truth: list[Pose2D],
    bursts: tuple[Burst, ...],
    rng: np.random.Generator,
) -> list[PoseEstimate]:
    own = [b for b in bursts if b.map_name == name]
    noise = rng.normal(size=(len(stamps), 3)) * (MAP_SIGMA_XY_M, MAP_SIGMA_XY_M, MAP_SIGMA_YAW_RAD)
    burst_noise = rng.normal(size=(len(stamps), 3)) * (0.3, 0.3, 0.1)
    estimates: list[PoseEstimate] = []
    for k, (stamp, pose) in enumerate(zip(stamps, truth, strict=True)):
        active = [b for b in own if b.start_step <= k < b.end_step]
        if any(b.kind == "lost" for b in active):
            estimates.append(PoseEstimate.lost(stamp, name, name, error="tracking lost"))
            continue
        jitter = noise[k]
        error = Pose2D.identity()
        for burst in active:
            if burst.kind == "jump":
                error = _JUMPS[burst.map_name] @ error
            elif burst.kind == "drift":
                error = _rotation_about(truth[burst.start_step], 0.01 * (k - burst.start_step))
            elif burst.kind == "noise":
                jitter = jitter + burst_noise[k]
        estimate = error @ pose @ Pose2D(*jitter)
        estimates.append(PoseEstimate(stamp, name, name, Status.OK, estimate))
    return estimates


#: The rigid offset of each map's ``jump`` burst.
_JUMPS = {
    "map1": Pose2D(-0.7, 0.5, -0.1),
    "map2": Pose2D(0.9, -0.6, 0.15),
    "map3": Pose2D(0.5, 0.8, 0.1),
    "map4": Pose2D(-0.6, -0.7, -0.12),
}


def _odometry(
    truth_at: Callable[[float], Pose2D], duration_s: float, rate_hz: float, rng: np.random.Generator
) -> list[PoseEstimate]:
    """Dead-reckoned odometry from the true motion, with scale errors and noise, stamped at
    ``rate_hz`` with a 3 ms phase offset against the steps (frame ``odom``)."""
    period_s = 1.0 / rate_hz
    times = [-0.003 + k * period_s for k in range(math.ceil(duration_s * rate_hz) + 2)]
    pose = Pose2D.identity()
    previous = truth_at(times[0])
    estimates = [
        PoseEstimate(seconds_to_ns(1.0 + times[0]), ODOM_SOURCE, ODOM_FRAME, Status.OK, pose)
    ]
    for t in times[1:]:
        current = truth_at(t)
        step = current.relative_to(previous)
        distance = math.hypot(step.x, step.y)
        heading = math.atan2(step.y, step.x) if distance > 0.0 else 0.0
        noisy = distance * ODOM_DISTANCE_SCALE + (
            rng.normal() * ODOM_SIGMA_DIST_M if distance > 0.0 else 0.0
        )
        turn = step.yaw * ODOM_TURN_SCALE + (
            rng.normal() * ODOM_SIGMA_YAW_RAD if distance > 0.0 else 0.0
        )
        pose = pose @ Pose2D(noisy * math.cos(heading), noisy * math.sin(heading), turn)
        estimates.append(
            PoseEstimate(seconds_to_ns(1.0 + t), ODOM_SOURCE, ODOM_FRAME, Status.OK, pose)
        )
        previous = current
    return estimates
