"""Benchmark: the optimizer backends on problems captured from real mapping runs.

Runs the mapper on the KITTI excerpt (all frames, default ``MapperConfig``) and on the demo's
``slam`` map drive of the 49 m sim loop (condition 1: wheel odometry, floor prior, loop
closing), capturing every local bundle adjustment the mapper asks for (its inputs, by wrapping
``local_mapping.bundle_adjust``), the loop closer's pose graph (wrapping
``loop_closer.optimize_pose_graph``) and, from each finished map, a full bundle adjustment (every
keyframe, every point seen by two or more keyframes; on the sim map with the floor prior).
Each problem is then solved by

- ``scipy``: ``bundle.bundle_adjust`` (scipy ``least_squares``, analytic sparse Jacobian; the
  mapper's budget for local BA, 60 evaluations and 3 Huber rounds for a full BA) and
  ``loop_closing.optimize_pose_graph``;
- ``gtsam``: ``full_bundle.gtsam_bundle_adjust`` (the same residual model as a gtsam 4.3
  factor graph, Levenberg-Marquardt; local BA capped at 3 and at 10 iterations, full BA at
  100) and, for the pose graph, ``BetweenFactorPose2`` edges with the same sigmas.

Every solution is scored with the product's own cost (``bundle.bundle_cost``: Huber cost of the
scale-weighted reprojection errors plus the priors; for the pose graph the sum of its squared
whitened residuals) and the RMS reprojection error (px at octave 0, observations within the
chi-square gate). Times are the process's CPU time per problem (gtsam: building the graph in
Python included); the local-BA rows sum costs, iterations and times over all of a run's
problems (RMS: their mean).

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/optimizer_backends.py
    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/optimizer_backends.py --only kitti
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any
from unittest import mock

import cv2
import gtsam
import numpy as np
from numpy.typing import NDArray

from robotstack.datasets.kitti import KittiSource
from robotstack.localizers.visual import local_mapping, loop_closer, mapping
from robotstack.localizers.visual.bundle import (
    BundleResult,
    Observations,
    PoseFactors,
    bundle_adjust,
    bundle_cost,
    inlier_mask,
    squared_errors,
)
from robotstack.localizers.visual.frontend import FrontEnd
from robotstack.localizers.visual.full_bundle import gtsam_bundle_adjust
from robotstack.localizers.visual.geometry3d import invert_pose
from robotstack.localizers.visual.loop_closing import (
    LoopConfig,
    LoopEdge,
    optimize_pose_graph,
    pose_graph,
)
from robotstack.localizers.visual.model import VisualMap, default_camera_mount
from robotstack.runtime.blas import single_threaded_blas
from robotstack.stereo import StereoCalibration

KITTI_DIR = Path("../shared/data/kitti-stereo-seq2")
#: gtsam Levenberg-Marquardt iteration caps (local BA as cheap as the mapper's budget allows).
GTSAM_LOCAL_ITERATIONS = (3, 10)
GTSAM_FULL_ITERATIONS = 100
#: scipy residual-evaluation budget of a full BA.
SCIPY_FULL_EVALUATIONS = 60


@dataclasses.dataclass(frozen=True)
class BundleProblem:
    """One bundle adjustment as ``bundle_adjust`` receives it."""

    T_cam_map: NDArray[np.float64]
    points: NDArray[np.float64]
    obs: Observations
    calibration: StereoCalibration
    scale_factor: float
    fixed_cameras: NDArray[np.bool_]
    factors: PoseFactors | None
    max_evaluations: int


@dataclasses.dataclass(frozen=True)
class GraphProblem:
    """One pose graph as ``optimize_pose_graph`` receives it."""

    poses: NDArray[np.float64]
    loops: list[LoopEdge]
    config: LoopConfig


@dataclasses.dataclass
class Captured:
    """What one mapping run asked the optimizers to solve."""

    name: str
    local: list[BundleProblem] = dataclasses.field(default_factory=list)
    graphs: list[GraphProblem] = dataclasses.field(default_factory=list)
    full: BundleProblem | None = None


@contextlib.contextmanager
def capturing(captured: Captured) -> Iterator[None]:
    """Record the mapper's local BA and pose-graph inputs while it runs."""

    def local(T_cam_map: Any, points: Any, obs: Observations, **kw: Any) -> BundleResult:
        assert kw.get("fixed_points") is None and kw.get("robust_rounds") is None
        captured.local.append(
            BundleProblem(
                np.array(T_cam_map),
                np.array(points),
                obs,
                kw["calibration"],
                kw["scale_factor"],
                np.array(kw["fixed_cameras"]),
                kw.get("factors"),
                kw["max_evaluations"],
            )
        )
        return bundle_adjust(T_cam_map, points, obs, **kw)

    def graph(poses: Any, loops: list[LoopEdge], config: LoopConfig) -> NDArray[np.float64]:
        captured.graphs.append(GraphProblem(np.array(poses), list(loops), config))
        return optimize_pose_graph(poses, loops, config)

    with (
        mock.patch.object(local_mapping, "bundle_adjust", local),
        mock.patch.object(loop_closer, "optimize_pose_graph", graph),
    ):
        yield


def full_problem(
    visual_map: VisualMap, calibration: StereoCalibration, scale_factor: float, floor: bool
) -> BundleProblem:
    """Whole-map BA of a finished map: every keyframe, the points two or more keyframes see."""
    cams, kps = [], []
    for k in range(visual_map.n_keyframes):
        sl = visual_map.keyframe_slice(k)
        idx = np.arange(sl.start, sl.stop)
        idx = idx[visual_map.kp_point[idx] >= 0]
        cams.append(np.full(len(idx), k))
        kps.append(idx)
    cam = np.concatenate(cams)
    kp = np.concatenate(kps)
    pt = visual_map.kp_point[kp].astype(np.int64)
    seen = np.bincount(pt, minlength=visual_map.n_points)
    keep = seen[pt] >= 2
    cam, kp, pt = cam[keep], kp[keep], pt[keep]
    used, point = np.unique(pt, return_inverse=True)
    uv = visual_map.kp_px[kp].astype(np.float64)
    depth = visual_map.kp_depth_m[kp].astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        right = uv[:, 0] - calibration.fx * calibration.baseline_m / depth
    right[~np.isfinite(depth)] = np.nan
    obs = Observations(cam, point, uv, right, visual_map.kp_octave[kp].astype(np.int64))
    T_cam_map = np.array([invert_pose(T) for T in visual_map.kf_T_map_cam])
    fixed = np.zeros(len(T_cam_map), dtype=bool)
    fixed[0] = True
    config = mapping.MapperConfig()
    factors = None
    if floor:
        base_z = float((visual_map.kf_T_map_cam[0] @ invert_pose(visual_map.T_base_cam))[2, 3])
        factors = PoseFactors(
            T_base_cam=visual_map.T_base_cam,
            floor_z_m=base_z,
            floor_sigma_m=config.floor_sigma_m,
            tilt_sigma_rad=config.tilt_sigma_rad,
        )
    return BundleProblem(
        T_cam_map, visual_map.pt_xyz[used], obs, calibration, scale_factor, fixed, factors, 60
    )


def capture_kitti() -> Captured:
    """Map the KITTI excerpt (default ``MapperConfig``) and capture its problems."""
    source = KittiSource(KITTI_DIR)
    front_end = FrontEnd()
    features = []
    while (frame := source.read()) is not None:
        features.append(front_end.extract(frame))
    captured = Captured("KITTI")
    mount = default_camera_mount(0.0)
    with capturing(captured):
        visual_map = mapping.build_map(
            features, calibration=features[0].calibration, T_base_cam=mount, condition="kitti"
        )
    first = captured.local[0]
    captured.full = full_problem(visual_map, first.calibration, first.scale_factor, floor=False)
    return captured


def capture_sim() -> Captured:
    """The demo's ``slam`` map drive of the sim loop (condition 1) and its problems."""
    from robotstack.runtime.demo.maps import build_map
    from robotstack.runtime.demo.settings import full

    captured = Captured("sim loop")
    with capturing(captured):
        visual_map = build_map(full().replace(mapper="slam"), 1)
    first = captured.local[0]
    captured.full = full_problem(visual_map, first.calibration, first.scale_factor, floor=True)
    return captured


# ---------------------------------------------------------------------------------- scoring


@dataclasses.dataclass(frozen=True)
class Score:
    cost: float
    rms_px: float
    iterations: int
    cpu_s: float


def score(p: BundleProblem, T_cam_map: NDArray[np.float64], points: NDArray[np.float64]) -> tuple:
    cost = bundle_cost(
        T_cam_map,
        points,
        p.obs,
        calibration=p.calibration,
        scale_factor=p.scale_factor,
        fixed_cameras=p.fixed_cameras,
        factors=p.factors,
    )
    err = squared_errors(T_cam_map, points, p.obs, p.calibration, p.scale_factor)
    good = inlier_mask(T_cam_map, points, p.obs, p.calibration, p.scale_factor)
    components = np.where(np.isfinite(p.obs.right_x_px), 3, 2)
    rms = float(np.sqrt(np.sum(err[good]) / max(1, np.sum(components[good]))))
    return cost, rms


def timed(solve: Callable[[], Any]) -> tuple[Any, float]:
    t0 = time.process_time()
    out = solve()
    return out, time.process_time() - t0


def scipy_bundle(p: BundleProblem, full: bool) -> Score:
    """``bundle_adjust`` with the mapper's budget, or with a full BA's (60 evaluations, 3
    Huber rounds)."""
    result, cpu = timed(
        lambda: bundle_adjust(
            p.T_cam_map,
            p.points,
            p.obs,
            calibration=p.calibration,
            scale_factor=p.scale_factor,
            fixed_cameras=p.fixed_cameras,
            factors=p.factors,
            max_evaluations=SCIPY_FULL_EVALUATIONS if full else p.max_evaluations,
            robust_rounds=3 if full else 2,
        )
    )
    cost, rms = score(p, result.T_cam_map, result.points)
    return Score(cost, rms, result.n_evaluations, cpu)


# ---------------------------------------------------------------------------------- gtsam


def gtsam_bundle(p: BundleProblem, iterations: int) -> Score:
    result, cpu = timed(
        lambda: gtsam_bundle_adjust(
            p.T_cam_map,
            p.points,
            p.obs,
            calibration=p.calibration,
            scale_factor=p.scale_factor,
            fixed_cameras=p.fixed_cameras,
            factors=p.factors,
            max_iterations=iterations,
        )
    )
    cost, rms = score(p, result.T_cam_map, result.points)
    return Score(cost, rms, result.n_evaluations, cpu)


def scipy_graph(g: GraphProblem) -> Score:
    out, cpu = timed(lambda: optimize_pose_graph(g.poses, g.loops, g.config))
    return Score(graph_cost(g, out), float("nan"), 0, cpu)


def graph_cost(g: GraphProblem, poses: NDArray[np.float64]) -> float:
    return float(np.sum(pose_graph(g.poses, g.loops, g.config).residuals(poses) ** 2))


def gtsam_graph(g: GraphProblem) -> Score:
    def solve() -> tuple[NDArray[np.float64], int]:
        edges = pose_graph(g.poses, g.loops, g.config)
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        for k, (x, y, yaw) in enumerate(g.poses.tolist()):
            values.insert(k, gtsam.Pose2(x, y, yaw))
        graph.add(gtsam.NonlinearEqualityPose2(0, gtsam.Pose2(*g.poses[0])))
        for a, b, m, s in zip(
            edges.first.tolist(), edges.second.tolist(), edges.measured, edges.sigma, strict=True
        ):
            noise = gtsam.noiseModel.Diagonal.Sigmas(s)
            graph.add(gtsam.BetweenFactorPose2(a, b, gtsam.Pose2(*m), noise))
        optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values)
        result = optimizer.optimize()
        out = np.array(
            [
                [result.atPose2(k).x(), result.atPose2(k).y(), result.atPose2(k).theta()]
                for k in range(len(g.poses))
            ]
        )
        return out, int(optimizer.iterations())

    (out, n_iter), cpu = timed(solve)
    return Score(graph_cost(g, out), float("nan"), n_iter, cpu)


# ---------------------------------------------------------------------------------- report


def row(problem: str, size: str, backend: str, s: Score) -> None:
    rms = "" if np.isnan(s.rms_px) else f"{s.rms_px:.3f}"
    print(
        f"| {problem} | {size} | {backend} | {s.cost:.1f} | {rms} | {s.iterations} | "
        f"{1e3 * s.cpu_s:.0f} |"
    )


def total(scores: list[Score]) -> Score:
    return Score(
        sum(s.cost for s in scores),
        float(np.mean([s.rms_px for s in scores])),
        sum(s.iterations for s in scores),
        sum(s.cpu_s for s in scores),
    )


def run(captured: Captured) -> None:
    n_obs = sum(len(p.obs) for p in captured.local)
    size = f"{len(captured.local)} problems, {n_obs} obs"
    name = f"{captured.name} local BA (sum)"
    row(name, size, "scipy", total([scipy_bundle(p, False) for p in captured.local]))
    for cap in GTSAM_LOCAL_ITERATIONS:
        scores = [gtsam_bundle(p, cap) for p in captured.local]
        row(name, size, f"gtsam LM (<= {cap} it)", total(scores))
    for g in captured.graphs:
        size = f"{len(g.poses)} nodes, {len(g.loops)} loops"
        row(f"{captured.name} pose graph", size, "scipy", scipy_graph(g))
        row(f"{captured.name} pose graph", size, "gtsam LM", gtsam_graph(g))
    if captured.full is not None:
        p = captured.full
        size = f"{len(p.T_cam_map)} keyframes, {len(p.points)} points, {len(p.obs)} obs"
        row(f"{captured.name} full BA", size, "scipy", scipy_bundle(p, True))
        row(f"{captured.name} full BA", size, "gtsam LM", gtsam_bundle(p, GTSAM_FULL_ITERATIONS))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", choices=["kitti", "sim"], default=None)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    single_threaded_blas()  # as the CLI runs
    if args.only != "sim" and not (KITTI_DIR / "calib.txt").is_file():
        print(f"KITTI excerpt not found at {KITTI_DIR}", file=sys.stderr)
        return 1
    runs = []
    if args.only != "sim":
        runs.append(capture_kitti())
    if args.only != "kitti":
        runs.append(capture_sim())
    print("| problem | size | backend | final cost | RMS px | iterations | CPU ms |")
    print("|---|---|---|---|---|---|---|")
    for captured in runs:
        run(captured)
    return 0


if __name__ == "__main__":
    sys.exit(main())
