"""Benchmark: visual mapping rate and map size, and alignment of two conditions' maps.

Frames are rendered (or read) first, untimed; then the front end and the mapper run over them,
single-threaded (``cv2.setNumThreads(1)``). The machine is shared: rates are reported from wall
time and from the thread's CPU time (what an idle core would deliver). Reports the mapping rate
(front end + mapper, and the mapper alone, split into plain tracking frames and keyframe frames:
local BA and culling), the map (keyframes, points, route length, file size, MB per 100 m), the
keyframe trajectory error against the source's ground truth (simulator, KITTI), and with
``--align-condition`` a second map of another condition aligned to the first.

    .venv/bin/python benchmarks/visual_mapping.py                       # sim office loop, VGA
    .venv/bin/python benchmarks/visual_mapping.py --align-condition 2
    .venv/bin/python benchmarks/visual_mapping.py --source kitti:../shared/data/kitti-stereo-seq2
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from robotstack.clock import ManualClock
from robotstack.datasets.kitti import read_kitti_ground_truth
from robotstack.evaluation import accuracy, to_matrices
from robotstack.localizers.visual.align import align_map
from robotstack.localizers.visual.frontend import FrontEnd
from robotstack.localizers.visual.geometry3d import invert_pose
from robotstack.localizers.visual.mapfile import save_map
from robotstack.localizers.visual.mapping import Mapper, MapperConfig
from robotstack.localizers.visual.model import VisualMap, default_camera_mount
from robotstack.runtime.blas import single_threaded_blas
from robotstack.sources import open_source
from robotstack.stereo import StereoFrame
from robotstack.tum import Trajectory

SIM = "sim:office?condition={condition}&route=loop"


def load(spec: str, limit: int | None) -> tuple[list[StereoFrame], np.ndarray, np.ndarray | None]:
    """Frames, camera mount and ground-truth base poses (N, 4, 4) of a source, if it has them."""
    source = open_source(spec, clock=ManualClock())
    frames: list[StereoFrame] = []
    while (limit is None or len(frames) < limit) and (frame := source.read()) is not None:
        frames.append(frame)
    mount = getattr(source, "T_base_cam", None)
    truth: Trajectory | None = getattr(source, "ground_truth", None)
    source.close()
    if mount is None:  # KITTI: the camera is base_link, ground truth is the left camera's
        mount = default_camera_mount(0.0)
        kitti = read_kitti_ground_truth(spec.partition(":")[2].partition("?")[0])
        poses = None if kitti is None else to_matrices(kitti) @ invert_pose(mount)
    else:
        poses = None if truth is None else to_matrices(truth)
    if poses is not None:
        poses = poses[: len(frames)]
    return frames, np.asarray(mount), poses


def build(
    frames: list[StereoFrame], mount: np.ndarray, condition: str, config: MapperConfig
) -> dict[str, object]:
    """Run front end + mapper with per-frame CPU and wall timings."""
    front_end = FrontEnd()
    mapper = Mapper(
        calibration=frames[0].calibration, T_base_cam=mount, condition=condition, config=config
    )
    extract_cpu, track_cpu, keyframe_cpu = [], [], []
    wall0 = time.perf_counter()
    for frame in frames:
        t0 = time.thread_time()
        features = front_end.extract(frame)
        t1 = time.thread_time()
        result = mapper.add(features)
        t2 = time.thread_time()
        extract_cpu.append(t1 - t0)
        (keyframe_cpu if result.keyframe else track_cpu).append(t2 - t1)
    wall = time.perf_counter() - wall0
    return {
        "map": mapper.finish(),
        "wall_s": wall,
        "extract_cpu": np.array(extract_cpu),
        "track_cpu": np.array(track_cpu),
        "keyframe_cpu": np.array(keyframe_cpu),
        "local_ba": mapper.n_local_ba,
        "culled_keyframes": mapper.n_culled_keyframes,
        "culled_points": mapper.n_culled_points,
        "triangulated_points": mapper.n_triangulated,
    }


def report(name: str, frames: list[StereoFrame], run: dict[str, object], truth) -> VisualMap:
    visual_map: VisualMap = run["map"]  # type: ignore[assignment]
    n = len(frames)
    extract = run["extract_cpu"]
    track = run["track_cpu"]
    keyframe = run["keyframe_cpu"]
    mapper_cpu = float(np.sum(track) + np.sum(keyframe))
    total_cpu = mapper_cpu + float(np.sum(extract))
    line = visual_map.reference_line
    length = float(np.sum(np.linalg.norm(np.diff(line, axis=0), axis=1)))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.map"
        t0 = time.perf_counter()
        save_map(visual_map, path)
        save_s = time.perf_counter() - t0
        size = path.stat().st_size
    w, h = frames[0].calibration.width, frames[0].calibration.height
    print(f"== {name}: {n} frames {w}x{h}, route {length:.1f} m")
    print(
        f"   mapping rate (front end + mapper): {n / run['wall_s']:.1f} frames/s wall, "  # type: ignore[operator]
        f"{n / total_cpu:.1f} frames/s CPU"
    )
    print(
        f"   mapper alone: {n / mapper_cpu:.1f} frames/s CPU; front end "
        f"{1e3 * np.mean(extract):.1f} ms/frame; tracking frames "
        f"{1e3 * np.mean(track):.1f} ms ({len(track)}), keyframe frames "
        f"{1e3 * np.mean(keyframe):.1f} ms ({len(keyframe)}: local BA + culling)"
    )
    print(
        f"   map: {visual_map.n_keyframes} keyframes (culled {run['culled_keyframes']}), "
        f"{visual_map.n_points} points ({run['triangulated_points']} triangulated, before "
        f"culling), {size / 1e6:.2f} MB, "
        f"{size / 1e6 / length * 100.0 if length else math.nan:.2f} MB per 100 m "
        f"(saved in {save_s:.2f} s)"
    )
    if truth is not None:
        stamps = [f.stamp_ns for f in frames]
        idx = [stamps.index(int(s)) for s in visual_map.kf_stamps_ns]
        gt = invert_pose(truth[0]) @ truth[idx]
        est = visual_map.kf_T_map_cam @ invert_pose(visual_map.T_base_cam)
        raw = accuracy(gt, est, "none").position_3d_m
        aligned = accuracy(gt, est, "se3").position_3d_m
        print(
            f"   keyframe ATE: RMSE {raw.rmse:.3f} m (max {raw.max:.3f}) in the map frame, "
            f"{aligned.rmse:.3f} m (max {aligned.max:.3f}) after SE(3) alignment"
        )
    return visual_map


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--source", default=None, help="source spec (default: sim office loop)")
    parser.add_argument("--condition", default="1", help="sim condition of the first map")
    parser.add_argument("--frames", type=int, default=None, help="at most this many frames")
    parser.add_argument("--align-condition", default=None, help="sim condition of a second map")
    parser.add_argument(
        "--triangulation-keyframes",
        type=int,
        default=0,
        help="MapperConfig.triangulation_keyframes (0: off, the default)",
    )
    args = parser.parse_args()
    config = MapperConfig(triangulation_keyframes=args.triangulation_keyframes)
    cv2.setNumThreads(1)
    single_threaded_blas()  # as the CLI runs
    spec = args.source or SIM.format(condition=args.condition)
    frames, mount, truth = load(spec, args.frames)
    first = report(spec, frames, build(frames, mount, args.condition, config), truth)
    if args.align_condition is not None:
        spec2 = SIM.format(condition=args.align_condition)
        frames2, mount2, truth2 = load(spec2, args.frames)
        second = report(
            spec2, frames2, build(frames2, mount2, args.align_condition, config), truth2
        )
        t0 = time.perf_counter()
        result = align_map(second, first, source=spec2)
        print(
            f"== alignment of condition {args.align_condition} to {args.condition}: "
            f"{result.n_relocalized}/{result.n_keyframes} keyframes relocalized, "
            f"{result.n_inliers} inliers, RMS {result.rms_m:.3f} m, max {result.max_m:.3f} m, "
            f"rotation RMS {math.degrees(result.rotation_rms_rad):.2f} deg; T_align "
            f"|t| {result.translation_m:.3f} m, angle {math.degrees(result.rotation_rad):.2f} deg "
            f"({time.perf_counter() - t0:.1f} s)"
        )


if __name__ == "__main__":
    main()
