"""Waypoint follower figures: cost of one ``command()`` and closed-loop path-following error.

Run: ``.venv/bin/python benchmarks/bench_follower.py``. The closed loop drives a unicycle at 50 Hz
along a 4 x 8 m rounded loop (0.3 m keyframe spacing) with Gaussian noise on the pose fed to the
follower, either ideal (the command is the velocity) or through the ruckig smoother with the
limits of ``configs/wheelchair.toml`` (no motor lag); the error is that of the *true* pose against
the line (as paper 001 Table III measures it against the closest waypoint).
"""

from __future__ import annotations

import math
import os
import statistics
import time
from pathlib import Path

import numpy as np

from robotstack.control.follower import (
    FollowerParams,
    FollowerState,
    TargetHeading,
    WaypointFollower,
)
from robotstack.control.reference_line import ReferenceLine
from robotstack.control.smoother import VelocitySmoother
from robotstack.drivers.joyunit.profile import load_profile
from robotstack.geometry import Pose2D
from robotstack.runtime.robot_config import load_robot_config

WHEELCHAIR = Path(__file__).resolve().parents[1] / "configs" / "wheelchair.toml"

DT_S = 0.02


def rounded_loop(
    width_m: float = 8.0, height_m: float = 4.0, radius_m: float = 1.0
) -> ReferenceLine:
    """A closed counter-clockwise loop with quarter-circle corners, keyframes every ~0.3 m."""
    pts: list[tuple[float, float]] = []
    straight_x, straight_y = width_m - 2 * radius_m, height_m - 2 * radius_m
    centres = [
        (width_m - radius_m, radius_m),
        (width_m - radius_m, height_m - radius_m),
        (radius_m, height_m - radius_m),
        (radius_m, radius_m),
    ]
    starts = [
        (radius_m, 0.0),
        (width_m, radius_m),
        (width_m - radius_m, height_m),
        (0.0, height_m - radius_m),
    ]
    dirs = [(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0)]
    lengths = [straight_x, straight_y, straight_x, straight_y]
    for k in range(4):
        n = max(1, round(lengths[k] / 0.3))
        (sx, sy), (dx, dy) = starts[k], dirs[k]
        pts.extend((sx + dx * lengths[k] * i / n, sy + dy * lengths[k] * i / n) for i in range(n))
        cx, cy = centres[k]
        a0 = -math.pi / 2 + k * math.pi / 2
        m = max(2, round(radius_m * math.pi / 2 / 0.3))
        pts.extend(
            (
                cx + radius_m * math.cos(a0 + (math.pi / 2) * j / m),
                cy + radius_m * math.sin(a0 + (math.pi / 2) * j / m),
            )
            for j in range(m)
        )
    pts.append(pts[0])
    return ReferenceLine.from_points(pts)


def step(pose: Pose2D, v: float, w: float) -> Pose2D:
    if abs(w) < 1e-9:
        return Pose2D(
            pose.x + v * DT_S * math.cos(pose.yaw), pose.y + v * DT_S * math.sin(pose.yaw), pose.yaw
        )
    r, yaw1 = v / w, pose.yaw + w * DT_S
    return Pose2D(
        pose.x + r * (math.sin(yaw1) - math.sin(pose.yaw)),
        pose.y - r * (math.cos(yaw1) - math.cos(pose.yaw)),
        yaw1,
    )


def wheelchair_smoother() -> VelocitySmoother:
    """The ruckig smoother with the limits of configs/wheelchair.toml on the joyunit-x profile."""
    config = load_robot_config(WHEELCHAIR, environ=os.environ)
    profile = load_profile(config.can.profile)
    limits = config.limits_for(profile)
    return VelocitySmoother(limits, track_m=profile.geometry.track_m)


def closed_loop(
    params: FollowerParams,
    sigma_m: float,
    sigma_rad: float,
    seed: int,
    smoother: VelocitySmoother | None = None,
) -> tuple[float, float, bool]:
    """(RMSE, max) of the true pose's distance to the line (m), and whether the goal was reached.
    With ``smoother``, the follower's command goes through it (jerk-limited) before the robot."""
    line = rounded_loop()
    follower = WaypointFollower(line, params)
    rng = np.random.default_rng(seed)
    start = line.points_m[0]
    pose = Pose2D(float(start[0]), float(start[1]), 0.0)
    errors: list[float] = []
    progress = 0.0
    for _ in range(20000):
        noisy = Pose2D(
            pose.x + rng.normal(0, sigma_m),
            pose.y + rng.normal(0, sigma_m),
            pose.yaw + rng.normal(0, sigma_rad),
        )
        cmd = follower.command(noisy)
        truth = line.project(pose.x, pose.y, from_s_m=max(0.0, progress - 0.5), window_m=1.5)
        progress = truth.s_m
        errors.append(truth.distance_m)
        if cmd.state is not FollowerState.FOLLOWING:
            return (
                math.sqrt(statistics.fmean(e * e for e in errors)),
                max(errors),
                cmd.state is FollowerState.GOAL_REACHED,
            )
        if smoother is None:
            pose = step(pose, cmd.v_m_s, cmd.omega_rad_s)
        else:
            shaped = smoother.step(cmd.v_m_s, cmd.omega_rad_s, DT_S)
            pose = step(pose, shaped.v_m_s, shaped.omega_rad_s)
    return math.sqrt(statistics.fmean(e * e for e in errors)), max(errors), False


def command_cost_us(n_vertices: int, calls: int = 20000) -> float:
    xs = np.linspace(0.0, n_vertices * 0.3, n_vertices)
    line = ReferenceLine.from_points(np.column_stack((xs, np.sin(xs / 5.0))))
    follower = WaypointFollower(line)
    poses = [
        Pose2D(float(x), math.sin(x / 5.0) + 0.05, 0.1) for x in np.linspace(0, xs[-1] * 0.9, calls)
    ]
    t0 = time.perf_counter()
    for pose in poses:
        follower.command(pose)
    return (time.perf_counter() - t0) / calls * 1e6


def main() -> None:
    for n in (100, 1000, 10000):
        print(f"command(): {command_cost_us(n):6.1f} us/call on a {n}-keyframe line")
    print(f"loop length {rounded_loop().length_m:.1f} m; true-pose error against the line")
    variants = [
        ("bearing, lookahead 1.0 m", FollowerParams()),
        ("bearing, lookahead 0.6 m", FollowerParams(lookahead_m=0.6)),
        ("bearing, 0.6 m interpolated", FollowerParams(lookahead_m=0.6, interpolate_target=True)),
        ("keyframe yaw, lookahead 1.0 m", FollowerParams(target_heading=TargetHeading.KEYFRAME)),
    ]
    noises = ((0.0, 0.0), (0.03, math.radians(1.0)), (0.10, math.radians(3.0)))
    rows = [(label, params, False) for label, params in variants]
    rows += [
        ("+ smoother, lookahead 1.0 m", FollowerParams(), True),
        ("+ smoother, lookahead 0.6 m", FollowerParams(lookahead_m=0.6), True),
    ]
    for label, params, smoothed in rows:
        for sigma_m, sigma_rad in noises:
            runs = [
                closed_loop(
                    params, sigma_m, sigma_rad, seed, wheelchair_smoother() if smoothed else None
                )
                for seed in range(3)
            ]
            rmse = max(r[0] for r in runs)
            worst = max(r[1] for r in runs)
            done = sum(r[2] for r in runs)
            print(
                f"{label:30s} noise {sigma_m * 100:3.0f} cm/{math.degrees(sigma_rad):.0f} deg: "
                f"RMSE {rmse:.3f} m, max {worst:.3f} m, goal {done}/3"
            )


if __name__ == "__main__":
    main()
