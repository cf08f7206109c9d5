"""Stereo render speed of the simulator (frames/s), one core.

Renders both eyes (with sensor noise) at poses along the office loop, for each resolution, after
the condition is baked. Prints wall-clock and process-CPU rates: on a shared machine the CPU rate
is what one free core would deliver, the wall rate what this run got.

    .venv/bin/python benchmarks/sim_render.py [--frames 120] [--condition 1]
"""

from __future__ import annotations

import argparse
import os
import time

import cv2
import numpy as np

from robotstack.runtime.blas import single_threaded_blas
from robotstack.sim.appearance import appearance_of
from robotstack.sim.renderer import StereoRenderer
from robotstack.sim.world import load_world


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--condition", default="1")
    parser.add_argument("--resolutions", default="VGA,HD720")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    single_threaded_blas()  # as the CLI runs
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    world = load_world("office")
    condition = world.condition(args.condition)
    started = time.perf_counter()
    appearance_of(world, condition)
    print(f"bake condition {condition.label}: {time.perf_counter() - started:.2f} s (once)")
    route = world.route("loop")
    stations = np.linspace(0.0, route.length_m, args.frames, endpoint=False)
    for resolution in args.resolutions.split(","):
        renderer = StereoRenderer(world, resolution=resolution)
        renderer.render(route.pose_at(0.0), condition)  # warm up (noise field)
        wall, cpu = time.perf_counter(), time.process_time()
        for k, station in enumerate(stations):
            renderer.render(route.pose_at(float(station)), condition, sequence=k)
        wall = time.perf_counter() - wall
        cpu = time.process_time() - cpu
        cal = renderer.calibration
        print(
            f"{resolution} {cal.width}x{cal.height}: {args.frames / wall:.1f} stereo frames/s "
            f"wall, {args.frames / cpu:.1f} frames/s per CPU second "
            f"({1000 * cpu / args.frames:.1f} ms CPU per stereo frame)"
        )
    print(f"load average: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
