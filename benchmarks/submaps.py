"""Benchmark: mapping through lost tracking (``build_atlas``, what ``map build`` runs by
default) against ``build_map`` (``map build --no-submaps``, which stops at a lost frame), with
every map's keyframe ATE against the ground truth.

Sequences: the KITTI excerpt (``../shared/data/kitti-stereo-seq2``) every ``--kitti-steps``-th
frame (default 1, 2, 3 and 4; floor off, the mapper's defaults, as ``map build`` on a
``kitti:`` source; ATE of the left camera) and the simulator's quick office route, condition 1,
every 9th frame (about 0.3 m apart; floor off, the mapper's defaults; ATE of base_link), and
with ``--demo-conditions`` the demo's quick map-construction drives of those conditions as
``benchmarks/slam_vs_orbslam3.py`` renders them (its ``sim_drive``; the mapper's defaults,
vision only, as that benchmark's ``default`` rows, where ``build_map`` loses track at the
route's corner in conditions 1 and 4; ATE of the left camera). Per
sequence: the build's events as they happen, then per map its submaps, keyframes and ATE =
position RMSE after a rigid SE(3) fit and after a similarity fit, Sim(3)
(:func:`robotstack.evaluation.accuracy`; a separate map is in its own frame, so the fit is
what compares it); then ``build_map`` over the same features: where it does not lose track,
whether the atlas's map is the very same map (every array equal), and the mapper's process CPU
per frame for both (front end excluded: the features are extracted once, beforehand).

    .venv/bin/python benchmarks/submaps.py [--no-sim] [--no-kitti] [--kitti-steps 1,2,3,4] \
        [--demo-conditions 1,4]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from robotstack.clock import ManualClock
from robotstack.datasets.kitti import KittiSource, read_kitti_ground_truth
from robotstack.evaluation import accuracy, associate, to_matrices
from robotstack.localizers.visual.atlas import build_atlas
from robotstack.localizers.visual.frontend import FrontEnd
from robotstack.localizers.visual.geometry3d import invert_pose
from robotstack.localizers.visual.mapping import MapperConfig, TrackingLostError, build_map
from robotstack.localizers.visual.model import StereoFeatures, VisualMap, default_camera_mount
from robotstack.runtime.demo.settings import quick
from robotstack.sources import open_source
from robotstack.stereo import StereoSource

ROOT = Path(__file__).resolve().parents[1]
KITTI = ROOT.parent / "shared" / "data" / "kitti-stereo-seq2"
SIM = "sim:office?condition=1&route=quick"

#: A map's keyframe poses to compare with the truth (camera for KITTI, base_link for the sim).
Poses = Callable[[VisualMap], NDArray[np.float64]]


def same_map(a: VisualMap, b: VisualMap) -> bool:
    """Every field equal (arrays by dtype and value, NaN equal to NaN)."""
    for name in a.__dataclass_fields__:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray):
            if x.dtype != y.dtype or not np.array_equal(x, y, equal_nan=True):
                return False
        elif x != y:
            return False
    return True


def report(
    name: str,
    features: list[StereoFeatures],
    *,
    mount: NDArray[np.float64],
    truth_stamps_ns: NDArray[np.int64],
    truth: NDArray[np.float64],
    poses: Poses,
) -> None:
    """Build through the atlas and with ``build_map``; print the events, every map's keyframe
    ATE, whether the maps are the same and the CPU per frame."""
    print(f"## {name}: {len(features)} frames")
    arguments = {
        "calibration": features[0].calibration,
        "T_base_cam": mount,
        "condition": name,
        "config": MapperConfig(),
    }
    cv2.setRNGSeed(0)
    cpu0 = time.process_time()
    maps = build_atlas(features, **arguments, on_event=lambda event: print(event.line()))
    atlas_cpu_s = time.process_time() - cpu0
    for atlas_map in maps:
        vm = atlas_map.visual_map
        match = associate(truth_stamps_ns, vm.kf_stamps_ns, max_dt_ns=1_000_000)
        ok = match >= 0
        est = poses(vm)[match[ok]]
        se3 = accuracy(truth[ok], est, "se3").position_3d_m
        sim3 = accuracy(truth[ok], est, "sim3").position_3d_m
        print(
            f"map of submaps {atlas_map.submaps}: {vm.n_keyframes} keyframes, {vm.n_points} "
            f"points, keyframe ATE SE(3) {se3.rmse:.3f} m (max {se3.max:.3f} m), Sim(3) "
            f"{sim3.rmse:.3f} m"
        )
    placed: list[int] = []
    cv2.setRNGSeed(0)
    cpu0 = time.process_time()
    try:
        plain: VisualMap | None = build_map(
            features, **arguments, on_frame=lambda r: placed.append(r.sequence)
        )
        verdict = "same map as build_map" if same_map(plain, maps[0].visual_map) else "DIFFERS"
    except TrackingLostError as exc:
        plain = None
        verdict = f"build_map stops: {exc}"
    plain_cpu_s = time.process_time() - cpu0
    done = len(placed) + (plain is None)
    print(
        f"{verdict}; mapper CPU per frame: atlas {1e3 * atlas_cpu_s / len(features):.0f} ms, "
        f"build_map {1e3 * plain_cpu_s / max(done, 1):.0f} ms (over its {done} frames)"
    )


def features_of(source: StereoSource, step: int, front_end: FrontEnd) -> list[StereoFeatures]:
    """Features of every ``step``-th frame of an open source (from its first)."""
    features = []
    index = 0
    while (frame := source.read()) is not None:
        if index % step == 0:
            features.append(front_end.extract(frame))
        index += 1
    return features


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--no-kitti", action="store_true")
    parser.add_argument("--no-sim", action="store_true")
    parser.add_argument("--kitti-steps", default="1,2,3,4", help="comma-separated frame steps")
    parser.add_argument(
        "--demo-conditions", default="", help="comma-separated conditions of the demo's drives"
    )
    args = parser.parse_args()
    cv2.setNumThreads(1)
    front_end = FrontEnd()
    if not args.no_kitti:
        truth = read_kitti_ground_truth(KITTI)
        if truth is None:
            raise SystemExit(f"{KITTI}: no poses.txt (ground truth)")
        for step in [int(s) for s in args.kitti_steps.split(",") if s]:
            kitti = KittiSource(KITTI)
            features = features_of(kitti, step, front_end)
            kitti.close()
            report(
                f"KITTI every {step}" if step > 1 else "KITTI all",
                features,
                mount=default_camera_mount(0.0),
                truth_stamps_ns=truth.stamps_ns,
                truth=to_matrices(truth),
                poses=lambda vm: vm.kf_T_map_cam,
            )
    if not args.no_sim:
        sim = open_source(SIM, clock=ManualClock(0))
        features = features_of(sim, 9, front_end)
        ground_truth = sim.ground_truth  # type: ignore[attr-defined]
        mount = np.asarray(sim.T_base_cam)  # type: ignore[attr-defined]
        sim.close()
        report(
            "sim quick condition 1, every 9",
            features,
            mount=mount,
            truth_stamps_ns=ground_truth.stamps_ns,
            truth=to_matrices(ground_truth),
            poses=lambda vm: vm.kf_T_map_cam @ invert_pose(vm.T_base_cam),
        )

    conditions = [int(c) for c in args.demo_conditions.split(",") if c]
    if conditions:
        from slam_vs_orbslam3 import sim_drive  # this folder's: the frames that benchmark maps

        with tempfile.TemporaryDirectory() as work:
            for c in conditions:
                drive = sim_drive(quick(), c, Path(work), f"sim quick cond {c}")
                source = KittiSource(drive.folder)
                features = features_of(source, 1, front_end)
                source.close()
                report(
                    drive.name,
                    features,
                    mount=drive.T_base_cam,
                    truth_stamps_ns=drive.stamps_ns,
                    truth=drive.T_world_cam,
                    poses=lambda vm: vm.kf_T_map_cam,
                )


if __name__ == "__main__":
    main()
