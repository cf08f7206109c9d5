"""Benchmark: visual localization rate against N maps, with per-stage timings.

Real KITTI stereo frames (../shared/data/kitti-stereo-seq2) resized to the ZED2's VGA (672x376) or
HD720 (1280x720) modes, intrinsics scaled with them (``--mode kitti``: at their own 1241x376), or
(``--source sim``) the simulator's office rendered at the mode. A map is built from frames at their
ground-truth poses (KITTI: the even frames; sim: one every 0.5 m); the other frames (KITTI: odd;
sim: 0.1 m apart, offset by 0.25 m) are localized, in order, in N copies of it (sim with
``--conditions``: in maps built under those conditions, so that the maps of other conditions are
lost on the window side and relocalize, as in multi-map use) (one localizer instance each, the
front end once per frame), repeated until ``--frames`` frames have run. OpenCV runs single-threaded
(``cv2.setNumThreads(1)``), so everything runs on one core.
Reports frames/s of the whole step (front end + all localizers) twice: from wall time, and from
the CPU time of the process, all its threads (what otherwise idle cores would deliver: the
machine is shared, and wall time includes waiting for the CPU), and the mean CPU time per frame
of each stage: ORB extraction (both eyes, each timed in the thread that ran it, so
``--parallel-eyes`` moves the right eye to a second core but keeps its CPU in the columns),
stereo matching, projection matching, PnP (RANSAC and refinement) and relocalization; then the
share of frames localized and the mean and largest position error of those against the ground
truth (m, base_link in the map frame, every map's estimates together).

    .venv/bin/python benchmarks/visual_localize.py --mode vga --maps 1,2,4,8
    .venv/bin/python benchmarks/visual_localize.py --mode hd720 --maps 1,4 --parallel-eyes
    .venv/bin/python benchmarks/visual_localize.py --mode hd720 --maps 1,4 --mono --first-level 1
    .venv/bin/python benchmarks/visual_localize.py --source sim --mode vga --maps 1,4
    .venv/bin/python benchmarks/visual_localize.py --source sim --conditions 1,2,3,4 --start-m 27
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from robotstack.clock import ManualClock
from robotstack.datasets.kitti import KittiSource, read_kitti_ground_truth
from robotstack.evaluation import to_matrices
from robotstack.localizers.visual.frontend import FrontEnd, FrontEndConfig
from robotstack.localizers.visual.localizer import STEREO_FEATURES, VisualLocalizer
from robotstack.localizers.visual.model import default_camera_mount
from robotstack.localizers.visual.posed_map import map_from_posed_frames
from robotstack.runtime.blas import single_threaded_blas
from robotstack.sim.source import SimSource
from robotstack.sources import open_source
from robotstack.stereo import StereoCalibration, StereoFrame

KITTI_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "kitti-stereo-seq2"
MODES = {"vga": (672, 376), "hd720": (1280, 720), "kitti": None}  # kitti: its own 1241x376


def resized_frames(mode: str) -> list[StereoFrame]:
    """Every KITTI frame resized to the mode's size, with the intrinsics scaled (``kitti``: as
    recorded)."""
    source = KittiSource(KITTI_DIR)
    size = MODES[mode]
    if size is None:
        return list(iter(source.read, None))
    width, height = size
    c = source.calibration
    sx, sy = width / c.width, height / c.height
    calib = StereoCalibration(
        width, height, c.fx * sx, c.fy * sy, c.cx * sx, c.cy * sy, c.baseline_m
    )
    frames = []
    while (frame := source.read()) is not None:
        left = np.asarray(cv2.resize(frame.left, size, interpolation=cv2.INTER_AREA), np.uint8)
        right = np.asarray(cv2.resize(frame.right, size, interpolation=cv2.INTER_AREA), np.uint8)
        frames.append(StereoFrame(frame.stamp_ns, left, right, calib, frame.sequence))
    return frames


def posed_kitti_frames(
    mode: str,
) -> tuple[list[StereoFrame], NDArray[np.float64], NDArray[np.float64]]:
    """:func:`resized_frames`, the camera mount (``T_base_cam``) and each frame's true
    ``T_map_cam`` (4x4, m; the map frame is base_link at the first frame); exits when the KITTI
    excerpt is absent."""
    if not (KITTI_DIR / "calib.txt").is_file():
        raise SystemExit(f"KITTI data not found at {KITTI_DIR}")
    frames = resized_frames(mode)
    mount = default_camera_mount(0.0)
    gt = read_kitti_ground_truth(KITTI_DIR)
    assert gt is not None
    T_world_cam = to_matrices(gt)
    T_map_cam: NDArray[np.float64] = mount @ np.linalg.inv(T_world_cam[0]) @ T_world_cam
    return frames, mount, T_map_cam


def sim_frames(
    mode: str, *, fps: float, start_m: float, laps: float, condition: int = 1
) -> tuple[list[StereoFrame], np.ndarray, np.ndarray]:
    """Simulator frames (office loop) at the mode, their camera poses and the mount."""
    resolution = "VGA" if mode == "vga" else "HD720"
    spec = (
        f"sim:office?resolution={resolution}&fps={fps:g}&start_m={start_m:g}&laps={laps:g}"
        f"&condition={condition}"
    )
    source = open_source(spec, clock=ManualClock())
    assert isinstance(source, SimSource)
    frames = []
    while (frame := source.read()) is not None:
        frames.append(frame)
    mount = np.asarray(source.T_base_cam)
    return frames, to_matrices(source.ground_truth) @ mount, mount


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--mode", choices=sorted(MODES), default="vga")
    parser.add_argument("--maps", default="1,2,4,8", help="comma-separated map counts")
    parser.add_argument(
        "--source",
        choices=("kitti", "sim"),
        default="kitti",
        help="real KITTI frames resized, or the simulator's office (condition 1) at the mode",
    )
    parser.add_argument("--frames", type=int, default=50, help="frames per measurement")
    parser.add_argument(
        "--conditions",
        default=None,
        help="sim only: map k is built under condition k of this list (cycled, e.g. 1,2,3,4), "
        "not N copies of one map; the frames run under --run-condition",
    )
    parser.add_argument("--run-condition", type=int, default=1, help="sim: condition driven")
    parser.add_argument(
        "--start-m",
        type=float,
        default=0.0,
        help="sim: where along the loop the stretch starts (0: south side, unchanged in all "
        "conditions; 27: the window side, where conditions differ)",
    )
    parser.add_argument("--features", type=int, default=None, help="ORB features per frame")
    parser.add_argument("--fast-threshold", type=int, default=None, help="FAST threshold")
    parser.add_argument("--levels", type=int, default=None, help="ORB pyramid levels")
    parser.add_argument(
        "--candidate-factor", type=float, default=None, help="candidates per kept keypoint"
    )
    parser.add_argument(
        "--first-level",
        type=int,
        default=0,
        help="finest pyramid level of the localized frames (the map keeps level 0)",
    )
    parser.add_argument(
        "--parallel-eyes",
        action="store_true",
        help="right-eye ORB in a worker thread (a second core: less wall time, same CPU columns)",
    )
    parser.add_argument(
        "--mono",
        action="store_true",
        help="localized frames without the right eye (no stereo; the map keeps stereo)",
    )
    args = parser.parse_args()
    if args.source == "sim" and MODES[args.mode] is None:
        parser.error("--mode kitti needs --source kitti")
    cv2.setNumThreads(1)
    single_threaded_blas()  # as the CLI runs
    default_features = 1000 if args.mode == "vga" else 1500
    tuning = {
        "fast_threshold": args.fast_threshold,
        "n_levels": args.levels,
        "candidate_factor": args.candidate_factor,
    }
    config = FrontEndConfig(
        n_features=args.features or default_features,
        parallel_eyes=args.parallel_eyes,
        **{k: v for k, v in tuning.items() if v is not None},
    )
    mapping_front_end = FrontEnd(config)
    config = dataclasses.replace(config, first_level=args.first_level, stereo=not args.mono)
    if args.source == "kitti":
        frames, mount, T_map_cam = posed_kitti_frames(args.mode)
        even = [mapping_front_end.extract(f) for f in frames[0::2]]
        maps = [map_from_posed_frames(even, list(T_map_cam[0::2]), T_base_cam=mount)]
        odd = frames[1::2]
        odd_T_map_cam = T_map_cam[1::2]
    else:
        by_condition = {}
        conditions = [int(c) for c in (args.conditions or "1").split(",")]
        for condition in sorted(set(conditions)):
            map_frames, map_poses, mount = sim_frames(
                args.mode, fps=1.0, start_m=args.start_m, laps=0.25, condition=condition
            )
            map_features = [mapping_front_end.extract(f) for f in map_frames]
            by_condition[condition] = map_from_posed_frames(
                map_features, list(map_poses), T_base_cam=mount
            )
        maps = [by_condition[c] for c in conditions]
        odd, odd_T_map_cam, _ = sim_frames(
            args.mode,
            fps=5.0,
            start_m=args.start_m + 0.25,
            laps=0.2,
            condition=args.run_condition,
        )
        frames = odd
    gt_xyz = (odd_T_map_cam @ np.linalg.inv(mount))[:, :3, 3]  # base_link in the map (m)
    visual_map = maps[0]
    print(
        f"mode {args.mode} {frames[0].calibration.width}x{frames[0].calibration.height}, "
        f"{config.n_features} features, FAST {config.fast_threshold}, {config.n_levels} levels, "
        f"{config.candidate_factor:g} candidates/feature, first level {config.first_level}, "
        f"stereo {config.stereo}, parallel eyes {config.parallel_eyes}, "
        f"map {visual_map.n_keyframes} keyframes "
        f"{visual_map.n_points} points; {args.frames} frames per row"
    )
    header = (
        f"{'maps':>4} {'wall Hz':>8} {'CPU Hz':>7} {'CPU ms':>7} {'orb':>6} {'stereo':>7} "
        f"{'proj':>6} {'pnp':>6} {'reloc':>6} {'ok %':>5} {'err m':>6} {'max m':>6}"
    )
    print(header)
    for n_maps in (int(n) for n in args.maps.split(",")):
        front_end = FrontEnd(config, stage_timer=time.thread_time_ns)
        localizers = [
            VisualLocalizer(maps[i % len(maps)], name=f"m{i}", stage_timer=time.thread_time_ns)
            for i in range(n_maps)
        ]
        ok = 0
        errors_m: list[float] = []
        start = time.perf_counter_ns()
        cpu_start = time.process_time_ns()
        for k in range(args.frames):
            frame = odd[k % len(odd)]
            if k and k % len(odd) == 0:
                for loc in localizers:  # the sequence restarts: a jump back, not a motion
                    loc.reset()
            stamp = frame.stamp_ns + (k // len(odd)) * 10_000_000_000
            features = front_end.extract(frame)
            for loc in localizers:
                if loc.update(stamp, {STEREO_FEATURES: features}).ok and loc.T_map_base is not None:
                    ok += 1
                    error = loc.T_map_base[:3, 3] - gt_xyz[k % len(odd)]
                    errors_m.append(float(np.linalg.norm(error)))
        wall_ms = (time.perf_counter_ns() - start) / args.frames / 1e6
        cpu_ms = (time.process_time_ns() - cpu_start) / args.frames / 1e6
        front_end.close()

        def stage(name: str, parts: list[dict[str, int]]) -> float:
            return float(sum(p.get(name, 0) for p in parts)) / float(args.frames) / 1e6

        locs = [loc.stage_ns for loc in localizers]
        print(
            f"{n_maps:>4} {1000.0 / wall_ms:>8.1f} {1000.0 / cpu_ms:>7.1f} {cpu_ms:>7.1f} "
            f"{stage('orb', [front_end.stage_ns]):>6.1f} "
            f"{stage('stereo', [front_end.stage_ns]):>7.1f} "
            f"{stage('projection_match', locs):>6.1f} {stage('pnp', locs):>6.1f} "
            f"{stage('relocalization', locs):>6.1f} {100.0 * ok / args.frames / n_maps:>5.0f} "
            f"{np.mean(errors_m) if errors_m else np.nan:>6.3f} "
            f"{max(errors_m, default=np.nan):>6.3f}"
        )
    mapping_front_end.close()
    print("stage columns: mean CPU ms per frame, summed over all maps; reloc includes its PnP")


if __name__ == "__main__":
    main()
