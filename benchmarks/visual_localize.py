"""Benchmark: visual localization rate against N maps, with per-stage timings.

Real KITTI stereo frames (../shared/data/kitti-stereo-seq2) resized to the ZED2's VGA (672x376)
or HD720 (1280x720) modes, intrinsics scaled with them. A map is built from the even frames at
their ground-truth poses; the odd frames are localized, in order, in N copies of it (one
localizer instance each, the front end once per frame), repeated until ``--frames`` frames have
run. OpenCV runs single-threaded (``cv2.setNumThreads(1)``), so everything runs on one core.
Reports frames/s of the whole step (front end + all localizers) twice: from wall time, and from
the CPU time of the thread (what an otherwise idle core would deliver: the machine is shared,
and wall time includes waiting for the CPU), and the mean CPU time per frame of each stage: ORB
extraction, stereo matching, projection matching, PnP (RANSAC and refinement) and
relocalization.

    .venv/bin/python benchmarks/visual_localize.py --mode vga --maps 1,2,4,8
    .venv/bin/python benchmarks/visual_localize.py --mode hd720 --maps 1
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np

from robotstack.drivers.zed2.frames import StereoCalibration, StereoFrame
from robotstack.drivers.zed2.kitti import KittiSource, read_kitti_ground_truth
from robotstack.evaluation import to_matrices
from robotstack.localizers.visual.frontend import FrontEnd, FrontEndConfig
from robotstack.localizers.visual.localizer import STEREO_FEATURES, VisualLocalizer
from robotstack.localizers.visual.model import default_camera_mount
from robotstack.localizers.visual.posed_map import map_from_posed_frames

KITTI_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "kitti-stereo-seq2"
MODES = {"vga": (672, 376), "hd720": (1280, 720)}


def resized_frames(mode: str) -> list[StereoFrame]:
    """Every KITTI frame resized to the mode's size, with the intrinsics scaled."""
    width, height = MODES[mode]
    source = KittiSource(KITTI_DIR)
    c = source.calibration
    sx, sy = width / c.width, height / c.height
    calib = StereoCalibration(
        width, height, c.fx * sx, c.fy * sy, c.cx * sx, c.cy * sy, c.baseline_m
    )
    frames = []
    while (frame := source.read()) is not None:
        size = (width, height)
        left = np.asarray(cv2.resize(frame.left, size, interpolation=cv2.INTER_AREA), np.uint8)
        right = np.asarray(cv2.resize(frame.right, size, interpolation=cv2.INTER_AREA), np.uint8)
        frames.append(StereoFrame(frame.stamp_ns, left, right, calib, frame.sequence))
    return frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--mode", choices=sorted(MODES), default="vga")
    parser.add_argument("--maps", default="1,2,4,8", help="comma-separated map counts")
    parser.add_argument("--frames", type=int, default=50, help="frames per measurement")
    parser.add_argument("--features", type=int, default=None, help="ORB features per frame")
    parser.add_argument(
        "--parallel-eyes",
        action="store_true",
        help="right-eye ORB in a worker thread (wall time only: its CPU is not in the CPU columns)",
    )
    args = parser.parse_args()
    cv2.setNumThreads(1)
    if not (KITTI_DIR / "calib.txt").is_file():
        raise SystemExit(f"KITTI data not found at {KITTI_DIR}")
    frames = resized_frames(args.mode)
    default_features = 1000 if args.mode == "vga" else 1500
    config = FrontEndConfig(
        n_features=args.features or default_features, parallel_eyes=args.parallel_eyes
    )
    mount = default_camera_mount(0.0)
    gt = read_kitti_ground_truth(KITTI_DIR)
    assert gt is not None
    T_world_cam = to_matrices(gt)
    T_map_cam = mount @ np.linalg.inv(T_world_cam[0]) @ T_world_cam
    mapping_front_end = FrontEnd(config)
    even = [mapping_front_end.extract(f) for f in frames[0::2]]
    visual_map = map_from_posed_frames(even, list(T_map_cam[0::2]), T_base_cam=mount)
    odd = frames[1::2]
    print(
        f"mode {args.mode} {frames[0].calibration.width}x{frames[0].calibration.height}, "
        f"{config.n_features} features, parallel eyes {config.parallel_eyes}, "
        f"map {visual_map.n_keyframes} keyframes "
        f"{visual_map.n_points} points; {args.frames} frames per row"
    )
    header = (
        f"{'maps':>4} {'wall Hz':>8} {'CPU Hz':>7} {'CPU ms':>7} {'orb':>6} {'stereo':>7} "
        f"{'proj':>6} {'pnp':>6} {'reloc':>6} {'ok %':>5}"
    )
    print(header)
    for n_maps in (int(n) for n in args.maps.split(",")):
        front_end = FrontEnd(config, stage_timer=time.thread_time_ns)
        localizers = [
            VisualLocalizer(visual_map, name=f"m{i}", stage_timer=time.thread_time_ns)
            for i in range(n_maps)
        ]
        ok = 0
        start = time.perf_counter_ns()
        cpu_start = time.thread_time_ns()
        for k in range(args.frames):
            frame = odd[k % len(odd)]
            if k and k % len(odd) == 0:
                for loc in localizers:  # the sequence restarts: a jump back, not a motion
                    loc.reset()
            stamp = frame.stamp_ns + (k // len(odd)) * 10_000_000_000
            features = front_end.extract(frame)
            for loc in localizers:
                ok += loc.update(stamp, {STEREO_FEATURES: features}).ok
        wall_ms = (time.perf_counter_ns() - start) / args.frames / 1e6
        cpu_ms = (time.thread_time_ns() - cpu_start) / args.frames / 1e6

        def stage(name: str, parts: list[dict[str, int]]) -> float:
            return float(sum(p.get(name, 0) for p in parts)) / float(args.frames) / 1e6

        locs = [loc.stage_ns for loc in localizers]
        print(
            f"{n_maps:>4} {1000.0 / wall_ms:>8.1f} {1000.0 / cpu_ms:>7.1f} {cpu_ms:>7.1f} "
            f"{stage('orb', [front_end.stage_ns]):>6.1f} "
            f"{stage('stereo', [front_end.stage_ns]):>7.1f} "
            f"{stage('projection_match', locs):>6.1f} {stage('pnp', locs):>6.1f} "
            f"{stage('relocalization', locs):>6.1f} {100.0 * ok / args.frames / n_maps:>5.0f}"
        )
    print("stage columns: mean CPU ms per frame, summed over all maps; reloc includes its PnP")


if __name__ == "__main__":
    main()
