"""Benchmark: time of one MapSelector.step for N maps (w = 100, updates running).

Run: .venv/bin/python benchmarks/selector_step.py [--steps 2000]
Prints median and 99th percentile per step (µs) for N = 2, 4, 16, 64 maps. The figure is wall
time on a shared machine: read the median, the tail shows scheduling noise.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from robotstack.estimate import ODOM_FRAME, PoseEstimate, Status
from robotstack.geometry import Pose2D
from robotstack.selection import MapSelector, SelectionStatus, SelectorParams

STEP_NS = 100_000_000


def bench(n_maps: int, steps: int, rng: np.random.Generator) -> list[float]:
    """Per-step wall times (s) after the warm-up, with noisy maps and one map jumping."""
    params = SelectorParams()
    names = [f"map{i}" for i in range(n_maps)]
    selector = MapSelector(names, params)
    total = params.window + steps
    noise = rng.normal(scale=0.01, size=(total, n_maps, 3))
    times: list[float] = []
    pose = Pose2D.identity()
    for k in range(total):
        pose = pose @ Pose2D(0.1, 0.0, 0.02)
        stamp = k * STEP_NS
        maps = {}
        for i, name in enumerate(names):
            dx, dy, dyaw = noise[k, i]
            if i == 0 and (k // 300) % 2 == 1:
                dx += 1.0  # map0 jumps in and out, so both algorithms do work
            maps[name] = PoseEstimate(
                stamp, name, name, Status.OK, Pose2D(pose.x + dx, pose.y + dy, pose.yaw + dyaw)
            )
        odom = PoseEstimate(stamp, "odometry", ODOM_FRAME, Status.OK, pose)
        start = time.perf_counter()
        result = selector.step(stamp, maps, odom)
        elapsed = time.perf_counter() - start
        if k >= params.window:
            assert result.status is SelectionStatus.SELECTED
            times.append(elapsed)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    print(f"{'maps':>5} {'median µs':>10} {'p99 µs':>8} {'steps':>6}")
    for n_maps in (2, 4, 16, 64):
        times = bench(n_maps, args.steps, rng)
        p99 = float(np.percentile(times, 99))
        print(
            f"{n_maps:>5} {statistics.median(times) * 1e6:>10.1f} {p99 * 1e6:>8.1f} {len(times):>6}"
        )


if __name__ == "__main__":
    main()
