"""Benchmark: the optimizer backends on problems captured from real mapping runs.

Runs the mapper on the KITTI excerpt (all frames, default ``MapperConfig``) and on the demo's
``slam`` map drive of the 49 m sim loop (condition 1: wheel odometry, floor prior, loop
closing), capturing every local bundle adjustment the mapper asks for (its inputs, by wrapping
``local_mapping.bundle_adjust``), the loop closer's pose graph (wrapping
``loop_closer.optimize_pose_graph``) and, from each finished map, a full bundle adjustment (every
keyframe, every point seen by two or more keyframes; on the sim map with the floor prior).
Each problem is then solved by

- ``scipy``: the product (``bundle.bundle_adjust`` with the mapper's budget,
  ``bundle.full_bundle_adjust``, ``loop_closing.optimize_pose_graph``: scipy
  ``least_squares``, analytic sparse Jacobians);
- ``gtsam``: the same residual model in gtsam 4.3 (``GenericStereoFactor3D`` /
  ``GenericProjectionFactorCal3_S2`` with Huber noise models, the floor and odometry factors as
  ``CustomFactor`` with analytic Jacobians, ``BetweenFactorPose2``, tight priors holding the
  fixed poses, ``LevenbergMarquardtOptimizer``, local BA capped at 3 and at 10 iterations);
  skipped with a message where gtsam is not installed.

Every solution is scored with the product's own cost (``bundle.bundle_cost``: Huber cost of the
scale-weighted reprojection errors plus the priors; for the pose graph the sum of its squared
whitened residuals) and the RMS reprojection error (px at octave 0, observations within the
chi-square gate). Times are the process's CPU time (all threads) per problem, graph
construction included, and of that the optimizer call alone (gtsam's ``optimize()``); the
local-BA row sums costs, iterations and times over all of a run's problems (RMS: their mean).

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
    full_bundle_adjust,
    inlier_mask,
    squared_errors,
)
from robotstack.localizers.visual.frontend import FrontEnd
from robotstack.localizers.visual.geometry3d import invert_pose
from robotstack.localizers.visual.loop_closing import (
    LoopConfig,
    LoopEdge,
    optimize_pose_graph,
    pose_graph,
    relative,
    relative_jacobians,
)
from robotstack.localizers.visual.model import VisualMap, default_camera_mount
from robotstack.runtime.blas import single_threaded_blas
from robotstack.stereo import StereoCalibration

try:
    import gtsam
except ImportError:  # the benchmark then reports scipy alone
    gtsam = None

KITTI_DIR = Path("../shared/data/kitti-stereo-seq2")
#: gtsam Levenberg-Marquardt iteration caps (local BA as cheap as the mapper's budget allows).
GTSAM_LOCAL_ITERATIONS = (3, 10)
GTSAM_FULL_ITERATIONS = 100
#: Prior sigma (rad, m) that holds a fixed camera: ``NonlinearEqualityPose3`` made LM three
#: times slower on these problems; the fixed poses are copied back unchanged.
FIXED_SIGMA = 1e-6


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
    solve_s: float  # of which the optimizer itself (gtsam: without building the graph)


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
    kw = {"calibration": p.calibration, "scale_factor": p.scale_factor, "factors": p.factors}
    if full:
        result, cpu = timed(lambda: full_bundle_adjust(p.T_cam_map, p.points, p.obs, **kw))
    else:
        result, cpu = timed(
            lambda: bundle_adjust(
                p.T_cam_map,
                p.points,
                p.obs,
                fixed_cameras=p.fixed_cameras,
                max_evaluations=p.max_evaluations,
                **kw,
            )
        )
    cost, rms = score(p, result.T_cam_map, result.points)
    return Score(cost, rms, result.n_evaluations, cpu, cpu)


# ---------------------------------------------------------------------------------- gtsam


def _floor_error(
    C: Any, z0: float, sigma_z: float, sigma_tilt: float
) -> Callable[[Any, Any, Any], NDArray[np.float64]]:
    """gtsam CustomFactor: the floor prior of :class:`PoseFactors` on one camera pose."""
    ad = C.inverse().AdjointMap()
    e3 = np.array([0.0, 0.0, 1.0])

    def error(this: Any, values: Any, H: Any) -> NDArray[np.float64]:
        B = values.atPose3(this.keys()[0]).compose(C)
        R = B.rotation().matrix()
        r = np.array(
            [(B.translation()[2] - z0) / sigma_z, R[0, 2] / sigma_tilt, R[1, 2] / sigma_tilt]
        )
        if H is not None:
            JB = np.zeros((3, 6))
            JB[0, 3:] = R[2] / sigma_z
            JB[1:, :3] = -(R @ _skew(e3))[:2] / sigma_tilt
            H[0] = JB @ ad
        return r

    return error


def _skew(v: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _planar(B: Any) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(x, y, yaw) of a base_link Pose3 and its 3x6 derivative by B's right increment."""
    R = B.rotation().matrix()
    t = B.translation()
    b = R[:, 0]
    P = np.zeros((3, 6))
    P[:2, 3:] = R[:2]
    db = -R @ _skew(np.array([1.0, 0.0, 0.0]))
    P[2, :3] = (b[0] * db[1] - b[1] * db[0]) / (b[0] ** 2 + b[1] ** 2)
    return np.array([t[0], t[1], np.arctan2(b[1], b[0])]), P


def _odometry_error(
    C: Any, motion: NDArray[np.float64], sigma: NDArray[np.float64]
) -> Callable[[Any, Any, Any], NDArray[np.float64]]:
    """gtsam CustomFactor: one odometry factor of :class:`PoseFactors` between two cameras."""
    ad = C.inverse().AdjointMap()
    one, two = np.array([0]), np.array([1])

    def error(this: Any, values: Any, H: Any) -> NDArray[np.float64]:
        keys = this.keys()
        pa, Pa = _planar(values.atPose3(keys[0]).compose(C))
        pb, Pb = _planar(values.atPose3(keys[1]).compose(C))
        poses = np.array([pa, pb])
        diff = relative(poses, one, two)[0] - motion
        diff[2] = (diff[2] + np.pi) % (2.0 * np.pi) - np.pi
        if H is not None:
            Ja, Jb = relative_jacobians(poses, one, two)
            H[0] = (Ja[0] @ Pa @ ad) / sigma[:, None]
            H[1] = (Jb[0] @ Pb @ ad) / sigma[:, None]
        return diff / sigma

    return error


def gtsam_bundle(p: BundleProblem, iterations: int) -> Score:
    def solve() -> tuple[NDArray[np.float64], NDArray[np.float64], int, float]:
        X = lambda k: gtsam.symbol("x", k)  # noqa: E731
        L = lambda j: gtsam.symbol("l", j)  # noqa: E731
        c = p.calibration
        K3 = gtsam.Cal3_S2Stereo(c.fx, c.fy, 0.0, c.cx, c.cy, c.baseline_m)
        K2 = gtsam.Cal3_S2(c.fx, c.fy, 0.0, c.cx, c.cy)
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        fixed = gtsam.noiseModel.Isotropic.Sigma(6, FIXED_SIGMA)
        for k, T in enumerate(p.T_cam_map):
            pose = gtsam.Pose3(invert_pose(T))
            values.insert(X(k), pose)
            if p.fixed_cameras[k]:
                graph.add(gtsam.PriorFactorPose3(X(k), pose, fixed))
        for j, xyz in enumerate(p.points):
            values.insert(L(j), gtsam.Point3(*xyz))
        huber2 = gtsam.noiseModel.mEstimator.Huber.Create(np.sqrt(5.991))
        huber3 = gtsam.noiseModel.mEstimator.Huber.Create(np.sqrt(7.815))
        sigmas = p.scale_factor ** p.obs.octave.astype(np.float64)
        models: dict[tuple[int, int], Any] = {}
        o = p.obs
        for i in range(len(o)):
            stereo = bool(np.isfinite(o.right_x_px[i]))
            key = (int(o.octave[i]), 3 if stereo else 2)
            if key not in models:
                models[key] = gtsam.noiseModel.Robust.Create(
                    huber3 if stereo else huber2,
                    gtsam.noiseModel.Isotropic.Sigma(key[1], float(sigmas[i])),
                )
            u, v = float(o.uv_px[i, 0]), float(o.uv_px[i, 1])
            if stereo:
                graph.add(
                    gtsam.GenericStereoFactor3D(
                        gtsam.StereoPoint2(u, float(o.right_x_px[i]), v),
                        models[key],
                        X(int(o.camera[i])),
                        L(int(o.point[i])),
                        K3,
                    )
                )
            else:
                graph.add(
                    gtsam.GenericProjectionFactorCal3_S2(
                        np.array([u, v]), models[key], X(int(o.camera[i])), L(int(o.point[i])), K2
                    )
                )
        f = p.factors
        if f is not None:
            C = gtsam.Pose3(invert_pose(f.T_base_cam))
            if f.floor_sigma_m is not None:
                unit = gtsam.noiseModel.Unit.Create(3)
                error = _floor_error(C, f.floor_z_m, f.floor_sigma_m, f.tilt_sigma_rad)
                for k in np.flatnonzero(~p.fixed_cameras).tolist():
                    graph.add(gtsam.CustomFactor(unit, [X(k)], error))
            for a, b, motion, sigma in zip(
                f.odom_first.tolist(),
                f.odom_second.tolist(),
                f.odom_motion,
                f.odom_sigma,
                strict=True,
            ):
                if p.fixed_cameras[a] and p.fixed_cameras[b]:
                    continue
                graph.add(
                    gtsam.CustomFactor(
                        gtsam.noiseModel.Unit.Create(3),
                        [X(a), X(b)],
                        _odometry_error(C, motion, sigma),
                    )
                )
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(iterations)
        optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
        result, solve_s = timed(optimizer.optimize)
        T_out = p.T_cam_map.copy()
        for k in np.flatnonzero(~p.fixed_cameras).tolist():
            T_out[k] = invert_pose(result.atPose3(X(k)).matrix())
        pts = np.array([result.atPoint3(L(j)) for j in range(len(p.points))])
        return T_out, pts, int(optimizer.iterations()), solve_s

    (T_out, pts, n_iter, solve_s), cpu = timed(solve)
    cost, rms = score(p, T_out, pts)
    return Score(cost, rms, n_iter, cpu, solve_s)


def scipy_graph(g: GraphProblem) -> Score:
    out, cpu = timed(lambda: optimize_pose_graph(g.poses, g.loops, g.config))
    return Score(graph_cost(g, out), float("nan"), 0, cpu, cpu)


def graph_cost(g: GraphProblem, poses: NDArray[np.float64]) -> float:
    return float(np.sum(pose_graph(g.poses, g.loops, g.config).residuals(poses) ** 2))


def gtsam_graph(g: GraphProblem) -> Score:
    def solve() -> tuple[NDArray[np.float64], int, float]:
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
        result, solve_s = timed(optimizer.optimize)
        out = np.array(
            [
                [result.atPose2(k).x(), result.atPose2(k).y(), result.atPose2(k).theta()]
                for k in range(len(g.poses))
            ]
        )
        return out, int(optimizer.iterations()), solve_s

    (out, n_iter, solve_s), cpu = timed(solve)
    return Score(graph_cost(g, out), float("nan"), n_iter, cpu, solve_s)


# ---------------------------------------------------------------------------------- report


def row(problem: str, size: str, backend: str, s: Score) -> None:
    rms = "" if np.isnan(s.rms_px) else f"{s.rms_px:.3f}"
    print(
        f"| {problem} | {size} | {backend} | {s.cost:.1f} | {rms} | {s.iterations} | "
        f"{1e3 * s.cpu_s:.0f} | {1e3 * s.solve_s:.0f} |"
    )


def total(scores: list[Score]) -> Score:
    return Score(
        sum(s.cost for s in scores),
        float(np.mean([s.rms_px for s in scores])),
        sum(s.iterations for s in scores),
        sum(s.cpu_s for s in scores),
        sum(s.solve_s for s in scores),
    )


def run(captured: Captured) -> None:
    backends: list[tuple[str, Callable[[BundleProblem, bool], Score]]] = [
        ("scipy (analytic)", scipy_bundle)
    ]
    n_obs = sum(len(p.obs) for p in captured.local)
    size = f"{len(captured.local)} problems, {n_obs} obs"
    name = f"{captured.name} local BA (sum)"
    row(name, size, "scipy (analytic)", total([scipy_bundle(p, False) for p in captured.local]))
    if gtsam is not None:
        for cap in GTSAM_LOCAL_ITERATIONS:
            scores = [gtsam_bundle(p, cap) for p in captured.local]
            row(name, size, f"gtsam LM (<= {cap} it)", total(scores))
        backends.append(("gtsam LM", lambda p, _full: gtsam_bundle(p, GTSAM_FULL_ITERATIONS)))
    for g in captured.graphs:
        size = f"{len(g.poses)} nodes, {len(g.loops)} loops"
        row(f"{captured.name} pose graph", size, "scipy (analytic)", scipy_graph(g))
        if gtsam is not None:
            row(f"{captured.name} pose graph", size, "gtsam LM", gtsam_graph(g))
    if captured.full is not None:
        p = captured.full
        size = f"{len(p.T_cam_map)} keyframes, {len(p.points)} points, {len(p.obs)} obs"
        for name, solve in backends:
            row(f"{captured.name} full BA", size, name, solve(p, True))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", choices=["kitti", "sim"], default=None)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    single_threaded_blas()  # as the CLI runs
    if gtsam is None:
        print("gtsam is not installed: scipy only (pip install 'gtsam>=4.3,<5')")
    if args.only != "sim" and not (KITTI_DIR / "calib.txt").is_file():
        print(f"KITTI excerpt not found at {KITTI_DIR}", file=sys.stderr)
        return 1
    runs = []
    if args.only != "sim":
        runs.append(capture_kitti())
    if args.only != "kitti":
        runs.append(capture_sim())
    print("| problem | size | backend | final cost | RMS px | iterations | CPU ms | solver ms |")
    print("|---|---|---|---|---|---|---|---|")
    for captured in runs:
        run(captured)
    return 0


if __name__ == "__main__":
    sys.exit(main())
