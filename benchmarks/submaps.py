"""Benchmark: mapping through lost tracking (``build_atlas``) on sequences where ``build_map``
loses track, with every map's keyframe ATE against the ground truth.

Sequences: the KITTI excerpt every 4th frame (``../shared/data/kitti-stereo-seq2``, floor off,
ATE of the left camera) and the simulator's quick office route, condition 1, every 9th frame
(about 0.3 m apart; floor off, the mapper's defaults; ATE of base_link). Per sequence: the
build's events as they happen, then per map its submaps, keyframes and ATE = position RMSE
after a rigid SE(3) fit (:func:`robotstack.evaluation.accuracy`; a separate map is in its own
frame, so the fit is what compares it).

    .venv/bin/python benchmarks/submaps.py [--no-sim] [--no-kitti]
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from robotstack.clock import ManualClock
from robotstack.datasets.kitti import KittiSource, read_kitti_ground_truth
from robotstack.evaluation import accuracy, associate, to_matrices
from robotstack.localizers.visual.atlas import AtlasMap, build_atlas
from robotstack.localizers.visual.frontend import FrontEnd
from robotstack.localizers.visual.geometry3d import invert_pose
from robotstack.localizers.visual.mapping import MapperConfig
from robotstack.localizers.visual.model import StereoFeatures, default_camera_mount
from robotstack.sources import open_source
from robotstack.stereo import StereoSource

ROOT = Path(__file__).resolve().parents[1]
KITTI = ROOT.parent / "shared" / "data" / "kitti-stereo-seq2"
SIM = "sim:office?condition=1&route=quick"

#: A map's keyframe poses to compare with the truth (camera for KITTI, base_link for the sim).
Poses = Callable[[AtlasMap], NDArray[np.float64]]


def report(
    name: str,
    features: list[StereoFeatures],
    *,
    mount: NDArray[np.float64],
    truth_stamps_ns: NDArray[np.int64],
    truth: NDArray[np.float64],
    poses: Poses,
) -> None:
    """Build through the atlas, print the events and every map's keyframe ATE."""
    print(f"## {name}: {len(features)} frames")
    maps = build_atlas(
        features,
        calibration=features[0].calibration,
        T_base_cam=mount,
        condition=name,
        config=MapperConfig(),
        on_event=lambda event: print(event.line()),
    )
    for atlas_map in maps:
        vm = atlas_map.visual_map
        match = associate(truth_stamps_ns, vm.kf_stamps_ns, max_dt_ns=1_000_000)
        ok = match >= 0
        ate = accuracy(truth[ok], poses(atlas_map)[match[ok]], "se3").position_3d_m
        print(
            f"map of submaps {atlas_map.submaps}: {vm.n_keyframes} keyframes, {vm.n_points} "
            f"points, keyframe ATE {ate.rmse:.3f} m (max {ate.max:.3f} m)"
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
    args = parser.parse_args()
    front_end = FrontEnd()
    if not args.no_kitti:
        truth = read_kitti_ground_truth(KITTI)
        if truth is None:
            raise SystemExit(f"{KITTI}: no poses.txt (ground truth)")
        kitti = KittiSource(KITTI)
        features = features_of(kitti, 4, front_end)
        kitti.close()
        report(
            "KITTI every 4",
            features,
            mount=default_camera_mount(0.0),
            truth_stamps_ns=truth.stamps_ns,
            truth=to_matrices(truth),
            poses=lambda m: m.visual_map.kf_T_map_cam,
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
            poses=lambda m: m.visual_map.kf_T_map_cam @ invert_pose(m.visual_map.T_base_cam),
        )


if __name__ == "__main__":
    main()
