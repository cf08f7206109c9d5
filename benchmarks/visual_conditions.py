"""Benchmark: localize every simulator condition in every condition's map (a 4 x 4 table).

For each condition a map is built from frames rendered along the route at known poses
(``map_from_posed_frames``: one keyframe every ``--map-step`` metres, ground-truth poses, so the
table isolates localization from mapping); then each condition is driven again, offset by half a
keyframe step, and localized in every map. Reports, per (run condition, map condition), the
failure ratio (frames LOST / frames) and the planar position RMSE and max of the OK frames
against ground truth (map and world frames coincide). Rendering dominates the run time.

    .venv/bin/python benchmarks/visual_conditions.py --fps 2
"""

from __future__ import annotations

import argparse

import numpy as np

from robotstack.clock import ManualClock
from robotstack.evaluation import to_matrices
from robotstack.localizers.visual.frontend import FrontEnd
from robotstack.localizers.visual.localizer import STEREO_FEATURES, VisualLocalizer
from robotstack.localizers.visual.model import StereoFeatures, VisualMap
from robotstack.localizers.visual.posed_map import map_from_posed_frames
from robotstack.sim.source import DEFAULT_SPEED_M_S, SimSource
from robotstack.sources import open_source


def drive(
    condition: str, *, fps: float, start_m: float, world: str, front_end: FrontEnd
) -> tuple[list[StereoFeatures], np.ndarray, np.ndarray]:
    """Features of one lap and the ground-truth camera poses (world frame) and mount."""
    spec = f"sim:{world}?condition={condition}&fps={fps:g}&start_m={start_m:g}"
    source = open_source(spec, clock=ManualClock())
    assert isinstance(source, SimSource)
    features = []
    while (frame := source.read()) is not None:
        features.append(front_end.extract(frame))
    T_world_base = to_matrices(source.ground_truth)
    mount = np.asarray(source.T_base_cam)
    source.close()
    return features, T_world_base @ mount, mount


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--world", default="office")
    parser.add_argument("--conditions", default="1,2,3,4")
    parser.add_argument("--fps", type=float, default=2.0, help="frame rate of the runs")
    parser.add_argument("--map-step", type=float, default=0.5, help="keyframe spacing (m)")
    args = parser.parse_args()
    conditions = args.conditions.split(",")
    front_end = FrontEnd()
    maps: dict[str, VisualMap] = {}
    for c in conditions:
        feats, T_world_cam, mount = drive(
            c,
            fps=DEFAULT_SPEED_M_S / args.map_step,
            start_m=0.0,
            world=args.world,
            front_end=front_end,
        )
        maps[c] = map_from_posed_frames(feats, list(T_world_cam), T_base_cam=mount, condition=c)
        print(f"map {c}: {maps[c].n_keyframes} keyframes, {maps[c].n_points} points", flush=True)
    print("\n" + f"{'run / map':>10} " + " ".join(f"{'map ' + m:>24}" for m in conditions))
    print(f"{'':>10} " + " ".join(f"{'fail %  RMSE m  max m':>24}" for _ in conditions))
    for run in conditions:
        feats, T_world_cam, mount = drive(
            run, fps=args.fps, start_m=args.map_step / 2, world=args.world, front_end=front_end
        )
        T_world_base = T_world_cam @ np.linalg.inv(mount)
        cells = []
        for m in conditions:
            loc = VisualLocalizer(maps[m], name=f"map{m}")
            errors = []
            for f, gt in zip(feats, T_world_base, strict=True):
                if loc.update(f.stamp_ns, {STEREO_FEATURES: f}).ok and loc.T_map_base is not None:
                    errors.append(float(np.hypot(*(loc.T_map_base[:2, 3] - gt[:2, 3]))))
            err = np.array(errors)
            fail = 100.0 * (1.0 - len(err) / len(feats))
            rmse = float(np.sqrt(np.mean(err**2))) if len(err) else float("nan")
            worst = float(err.max()) if len(err) else float("nan")
            cells.append(f"{fail:6.1f} {rmse:7.3f} {worst:6.3f}")
        print(f"{'run ' + run:>10} " + " ".join(f"{c:>24}" for c in cells), flush=True)


if __name__ == "__main__":
    main()
