"""Trajectory evaluation against ground truth (numpy only): the metrics of paper 001.

- Association: every ground-truth stamp is a localization try; the estimate with the nearest
  stamp within ``max_dt_ns`` answers it, or the try failed (no estimate: the localizer was LOST).
- Position error, 3D and planar (x, y), and rotation error (3D angle and yaw): max, mean ± SD,
  RMSE, raw and after a rigid alignment of the estimate onto the ground truth (least squares,
  Umeyama/Kabsch without scale: SE(3) on 3D positions, SE(2) on planar ones).
- Failure ratio: failed tries / all tries (paper 001, Table IV). Failure time: from a failed try
  to the next successful one (s), per failure episode: max, mean ± SD.

Trajectories are :class:`robotstack.tum.Trajectory` (stamps in ns, positions in m, Hamilton
quaternions). KITTI pose files (12 values a line, camera optical frame) are read by
:func:`robotstack.kitti.read_kitti_poses`, stamped from ``times.txt`` when present.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from robotstack.errors import InputError
from robotstack.geometry import quaternions_to_matrices, wrap_angles
from robotstack.kitti import read_kitti_poses
from robotstack.tum import Trajectory, read_tum


def read_trajectory(
    path: str | Path,
    *,
    kitti: bool | None = None,
    camera_mount: NDArray[np.float64] | None = None,
) -> Trajectory:
    """A TUM or KITTI file; ``kitti=None`` tells them apart by the first line's column count.
    ``camera_mount`` applies to KITTI files (see :func:`read_kitti_poses`)."""
    path = Path(path)
    if kitti is None:
        try:
            with path.open(encoding="utf-8") as handle:
                first = next((ln for ln in handle if ln.strip() and not ln.startswith("#")), "")
        except (OSError, UnicodeDecodeError) as exc:
            raise InputError(f"cannot read trajectory: {exc}", source=str(path)) from exc
        kitti = len(first.split()) == 12
    return read_kitti_poses(path, camera_mount=camera_mount) if kitti else read_tum(path)


@dataclass(frozen=True)
class ErrorStats:
    """Summary of an error sample: ``count``, ``max``, ``mean``, ``std``, ``rmse`` (NaN if
    empty)."""

    count: int
    max: float
    mean: float
    std: float
    rmse: float

    @staticmethod
    def of(values: NDArray[np.float64]) -> ErrorStats:
        """Statistics of a 1-D sample."""
        v = np.asarray(values, dtype=np.float64)
        if len(v) == 0:
            nan = float("nan")
            return ErrorStats(0, nan, nan, nan, nan)
        return ErrorStats(
            len(v),
            float(v.max()),
            float(v.mean()),
            float(v.std()),
            float(np.sqrt(np.mean(v * v))),
        )


def associate(
    gt_stamps_ns: NDArray[np.int64], est_stamps_ns: NDArray[np.int64], *, max_dt_ns: int
) -> NDArray[np.int64]:
    """For each ground-truth stamp the index of the nearest estimate within ``max_dt_ns``, or -1;
    each estimate answers at most one stamp (the nearest)."""
    result = np.full(len(gt_stamps_ns), -1, dtype=np.int64)
    if len(est_stamps_ns) == 0 or len(gt_stamps_ns) == 0:
        return result
    pos = np.searchsorted(est_stamps_ns, gt_stamps_ns)
    left = np.clip(pos - 1, 0, len(est_stamps_ns) - 1)
    right = np.clip(pos, 0, len(est_stamps_ns) - 1)
    d_left = np.abs(gt_stamps_ns - est_stamps_ns[left])
    d_right = np.abs(est_stamps_ns[right] - gt_stamps_ns)
    nearest = np.where(d_right < d_left, right, left)
    dt = np.minimum(d_left, d_right)
    candidate = np.where(dt <= max_dt_ns, nearest, -1)
    # an estimate claimed by several stamps keeps only the closest one
    order = np.lexsort((dt, candidate))
    seen: set[int] = set()
    for i in order:
        c = int(candidate[i])
        if c >= 0 and c not in seen:
            seen.add(c)
            result[i] = c
    return result


def fit_similarity(
    source: NDArray[np.float64], target: NDArray[np.float64], *, with_scale: bool
) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]:
    """Least-squares scale, rotation and translation with ``target ≈ s * R @ source + t``
    (Umeyama via SVD; ``s`` is 1 unless ``with_scale``; any dimension: (N, 3), (N, 2))."""
    if len(source) < source.shape[1]:
        raise InputError(f"alignment needs at least {source.shape[1]} matched poses")
    mu_s, mu_t = source.mean(axis=0), target.mean(axis=0)
    cov = (target - mu_t).T @ (source - mu_s) / len(source)
    u, sv, vt = np.linalg.svd(cov)
    d = np.ones(source.shape[1])
    d[-1] = np.sign(np.linalg.det(u @ vt)) or 1.0
    rotation = u @ np.diag(d) @ vt
    scale = 1.0
    if with_scale:
        variance = float(np.mean(np.sum((source - mu_s) ** 2, axis=1)))
        scale = float(np.sum(sv * d) / variance) if variance > 0 else 1.0
    return scale, rotation, mu_t - scale * rotation @ mu_s


def fit_rigid(
    source: NDArray[np.float64], target: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Least-squares rotation and translation with ``target ≈ R @ source + t`` (Umeyama without
    scale; :func:`fit_similarity`)."""
    _, rotation, translation = fit_similarity(source, target, with_scale=False)
    return rotation, translation


@dataclass(frozen=True)
class AccuracyResult:
    """Errors of the matched poses under one alignment (``"none"``, ``"se3"``, ``"se2"``,
    ``"sim3"``: SE(3) with a scale, evo's ``-as``, for a trajectory whose scale is off).
    ``T_align`` is the rigid part; ``scale`` multiplies the estimate's positions first."""

    alignment: str
    position_3d_m: ErrorStats
    position_planar_m: ErrorStats
    rotation_rad: ErrorStats
    yaw_rad: ErrorStats
    T_align: NDArray[np.float64]
    scale: float = 1.0


@dataclass(frozen=True)
class EvaluationResult:
    """All metrics of one estimate against ground truth."""

    tries: int
    localized: int
    failure_ratio: float
    failure_time_s: ErrorStats
    accuracy: tuple[AccuracyResult, ...]


def _yaw(r: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.arctan2(r[:, 1, 0], r[:, 0, 0])


def accuracy(gt: NDArray[np.float64], est: NDArray[np.float64], alignment: str) -> AccuracyResult:
    """Errors of matched (N, 4, 4) pose pairs after ``alignment`` of ``est`` onto ``gt``."""
    T = np.eye(4)
    scale = 1.0
    if alignment in ("se3", "sim3"):
        scale, T[:3, :3], T[:3, 3] = fit_similarity(
            est[:, :3, 3], gt[:, :3, 3], with_scale=alignment == "sim3"
        )
    elif alignment == "se2":
        r2, t2 = fit_rigid(est[:, :2, 3], gt[:, :2, 3])
        T[:2, :2], T[:2, 3] = r2, t2
    elif alignment != "none":
        raise InputError(f"unknown alignment {alignment!r} (none, se3, se2, sim3)", field="align")
    scaled = est.copy()
    scaled[:, :3, 3] *= scale
    aligned = T @ scaled
    diff = aligned[:, :3, 3] - gt[:, :3, 3]
    rel = np.einsum("nji,njk->nik", gt[:, :3, :3], aligned[:, :3, :3])
    cos = np.clip((np.trace(rel, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    yaw_err = np.abs(wrap_angles(_yaw(aligned[:, :3, :3]) - _yaw(gt[:, :3, :3])))
    return AccuracyResult(
        alignment=alignment,
        position_3d_m=ErrorStats.of(np.linalg.norm(diff, axis=1)),
        position_planar_m=ErrorStats.of(np.linalg.norm(diff[:, :2], axis=1)),
        rotation_rad=ErrorStats.of(np.arccos(cos)),
        yaw_rad=ErrorStats.of(yaw_err),
        T_align=T,
        scale=scale,
    )


def failure_times_s(
    stamps_ns: NDArray[np.int64], success: NDArray[np.bool_]
) -> NDArray[np.float64]:
    """Per failure episode, the time (s) from its first failed try to the next success; an
    episode still open at the end lasts until the last try."""
    times: list[float] = []
    start: int | None = None
    for stamp, ok in zip(stamps_ns.tolist(), success.tolist(), strict=True):
        if not ok and start is None:
            start = stamp
        elif ok and start is not None:
            times.append((stamp - start) / 1e9)
            start = None
    if start is not None:
        times.append((int(stamps_ns[-1]) - start) / 1e9)
    return np.asarray(times, dtype=np.float64)


def to_matrices(trajectory: Trajectory) -> NDArray[np.float64]:
    """(N, 4, 4) poses of a trajectory."""
    poses = np.tile(np.eye(4), (len(trajectory), 1, 1))
    poses[:, :3, :3] = quaternions_to_matrices(trajectory.rows[:, 3:7])
    poses[:, :3, 3] = trajectory.rows[:, :3]
    return poses


def evaluate(
    gt: Trajectory,
    est: Trajectory,
    *,
    max_dt_ns: int = 20_000_000,
    alignments: tuple[str, ...] = ("none",),
) -> EvaluationResult:
    """Accuracy (per alignment), failure ratio and failure time of ``est`` against ``gt``."""
    match = associate(gt.stamps_ns, est.stamps_ns, max_dt_ns=max_dt_ns)
    ok = match >= 0
    gt_m = to_matrices(gt)[ok]
    est_m = to_matrices(est)[match[ok]]
    results = tuple(accuracy(gt_m, est_m, a) for a in alignments) if ok.any() else ()
    tries = len(gt)
    return EvaluationResult(
        tries=tries,
        localized=int(ok.sum()),
        failure_ratio=float(1.0 - ok.mean()) if tries else float("nan"),
        failure_time_s=ErrorStats.of(failure_times_s(gt.stamps_ns, ok)),
        accuracy=results,
    )
