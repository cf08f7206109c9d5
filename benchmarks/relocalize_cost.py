"""Benchmark: the cost and result of one relocalization try, a lost map's every try.

Real KITTI stereo frames (../shared/data/kitti-stereo-seq2) at a mode of
``benchmarks/visual_localize.py`` (``--mode vga``, ``hd720``, ``kitti``); the map is built from the
even frames at their ground-truth poses, and every odd frame is relocalized from scratch in it
(the localizer reset before each: no motion model, the place index's candidates, PnP RANSAC,
refinement, local-map search), ``--repeats`` times. OpenCV runs single-threaded. Prints the
frames relocalized, the mean and largest position error of those against the ground truth (m,
base_link in the map frame), and the CPU time per try of this thread (ms: mean, 90th percentile,
largest) with its PnP (RANSAC and refinement) and projection-search parts.

    .venv/bin/python benchmarks/relocalize_cost.py --mode hd720
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np
from visual_localize import MODES, posed_kitti_frames

from robotstack.localizers.visual.frontend import FrontEnd, FrontEndConfig
from robotstack.localizers.visual.localizer import STEREO_FEATURES, VisualLocalizer
from robotstack.localizers.visual.posed_map import map_from_posed_frames
from robotstack.runtime.blas import single_threaded_blas


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--mode", choices=sorted(MODES), default="hd720")
    parser.add_argument("--repeats", type=int, default=3, help="passes over the odd frames")
    args = parser.parse_args()
    frames, mount, T_map_cam = posed_kitti_frames(args.mode)
    cv2.setNumThreads(1)
    single_threaded_blas()
    front_end = FrontEnd(FrontEndConfig(n_features=1000 if args.mode == "vga" else 1500))
    even = [front_end.extract(f) for f in frames[0::2]]
    visual_map = map_from_posed_frames(even, list(T_map_cam[0::2]), T_base_cam=mount)
    odd = [front_end.extract(f) for f in frames[1::2]]
    gt_xyz = (T_map_cam[1::2] @ np.linalg.inv(mount))[:, :3, 3]
    front_end.close()
    loc = VisualLocalizer(visual_map, name="m", stage_timer=time.thread_time_ns)
    cpu_ms: list[float] = []
    pnp_ms: list[float] = []
    proj_ms: list[float] = []
    errors_m: list[float] = []
    for repeat in range(args.repeats):
        for k, features in enumerate(odd):
            loc.reset()
            start = time.thread_time_ns()
            estimate = loc.update(features.stamp_ns, {STEREO_FEATURES: features})
            cpu_ms.append((time.thread_time_ns() - start) / 1e6)
            pnp_ms.append(loc.stage_ns.get("pnp", 0) / 1e6)
            proj_ms.append(loc.stage_ns.get("projection_match", 0) / 1e6)
            if repeat == 0 and estimate.ok and loc.T_map_base is not None:
                errors_m.append(float(np.linalg.norm(loc.T_map_base[:3, 3] - gt_xyz[k])))
    print(
        f"mode {args.mode}, map {visual_map.n_keyframes} keyframes {visual_map.n_points} points; "
        f"{len(odd)} frames x {args.repeats}"
    )
    print(
        f"relocalized {len(errors_m)}/{len(odd)}, error mean {np.mean(errors_m):.4f} "
        f"max {max(errors_m, default=np.nan):.4f} m; CPU ms per try: mean {np.mean(cpu_ms):.1f} "
        f"p90 {np.percentile(cpu_ms, 90):.1f} max {max(cpu_ms):.1f}, of which PnP "
        f"{np.mean(pnp_ms):.1f}, projection search {np.mean(proj_ms):.1f}"
    )


if __name__ == "__main__":
    main()
