"""Per-frame cost of the ZED2 image path: YUYV side-by-side buffer -> grayscale -> split ->
rectify both eyes (fixed-point remap), at VGA and HD720.

Run: .venv/bin/python benchmarks/zed2_rectify.py [--frames 200] [--threads 1]
Target: both eyes rectified at HD720 in under 5 ms on one core (``--threads 1``).
"""

from __future__ import annotations

import argparse
import os
import time

import cv2
import numpy as np

from robotstack.drivers.zed2.modes import MODES, Mode
from robotstack.drivers.zed2.pipeline import StereoDecoder
from robotstack.drivers.zed2.rectify import Rectifier, StereoRig


def sample_rig(mode: Mode) -> StereoRig:
    """A ZED2-like rig for ``mode``: distortion and a small rotation between the eyes."""
    scale = mode.eye_width / 1280
    fx = 533.0 * scale
    K = np.array([[fx, 0, mode.eye_width / 2 + 4], [0, fx, mode.height / 2 + 2], [0, 0, 1.0]])
    D = np.array([-0.042, 0.011, 0.0006, -0.0004, -0.005])
    R, _ = cv2.Rodrigues(np.array([0.0042, -0.0087, 0.0023]))
    return StereoRig(mode.eye_size, K, D, K.copy(), D * 0.95, R,
                     np.array([-0.12, 0.0004, -0.0006]), "benchmark")  # fmt: skip


def measure(mode: Mode, frames: int, map_type: int) -> dict[str, float]:
    """Per-frame wall time (min, median, p90) and CPU time of this thread (median), in ms.

    With one OpenCV thread all work runs on the calling thread, so its CPU time is the one-core
    cost even when other processes share the machine (wall time then includes waiting).
    """
    rectifier = Rectifier.from_rig(sample_rig(mode), map_type=map_type)
    decoder = StereoDecoder(mode.width, mode.height, rectifier, color=False)
    rng = np.random.default_rng(0)
    buffer = rng.integers(0, 256, (mode.height, mode.width, 2), dtype=np.uint8)
    for _ in range(10):
        decoder(buffer)
    wall, cpu = [], []
    for _ in range(frames):
        start, start_cpu = time.perf_counter(), time.thread_time()
        decoder(buffer)
        cpu.append((time.thread_time() - start_cpu) * 1000)
        wall.append((time.perf_counter() - start) * 1000)
    return {
        "min": float(np.min(wall)),
        "median": float(np.median(wall)),
        "p90": float(np.percentile(wall, 90)),
        "cpu_median": float(np.median(cpu)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument(
        "--threads", type=int, default=1, help="cv2.setNumThreads (0: OpenCV default)"
    )
    args = parser.parse_args()
    if args.threads:
        cv2.setNumThreads(args.threads)
    print(f"OpenCV {cv2.__version__}, threads {cv2.getNumThreads()}, load {os.getloadavg()[0]:.1f}")
    for name in ("VGA", "HD720"):
        for label, map_type in (("CV_16SC2", cv2.CV_16SC2), ("CV_32FC1", cv2.CV_32FC1)):
            r = measure(MODES[name], args.frames, map_type)
            print(f"{name:6s} {label} split+gray+rectify both eyes: wall min {r['min']:.2f} ms, "
                  f"median {r['median']:.2f} ms, p90 {r['p90']:.2f} ms; thread CPU median "
                  f"{r['cpu_median']:.2f} ms ({args.frames} frames)")  # fmt: skip


if __name__ == "__main__":
    main()
