"""Evaluation metrics: association, rigid alignment, position/rotation errors, failures."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from robotstack.errors import InputError
from robotstack.evaluation import (
    ErrorStats,
    associate,
    evaluate,
    failure_times_s,
    fit_rigid,
    read_trajectory,
    to_matrices,
)
from robotstack.geometry import matrices_to_quaternions, quaternions_to_matrices
from robotstack.kitti import read_kitti_poses
from robotstack.tum import Trajectory, trajectory_from_matrices, write_tum


def rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def spiral(n: int = 40) -> np.ndarray:
    poses = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        a = 0.1 * i
        poses[i, :3, :3] = rotation(np.array([0.1, 0.2, 1.0]), a)
        poses[i, :3, 3] = [3 * math.cos(a), 3 * math.sin(a), 0.05 * i]
    return poses


def stamps(n: int) -> np.ndarray:
    return np.arange(n, dtype=np.int64) * 100_000_000 + 1_000_000_000


def test_quaternion_round_trip_covers_all_branches() -> None:
    rng = np.random.default_rng(0)
    q = rng.normal(size=(200, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= np.where(q[:, 3:4] < 0, -1, 1)
    back = matrices_to_quaternions(quaternions_to_matrices(q))
    assert np.allclose(back, q, atol=1e-9)
    half_turns = np.array([np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1])])
    assert np.allclose(quaternions_to_matrices(matrices_to_quaternions(half_turns)), half_turns)


def test_fit_rigid_recovers_transform() -> None:
    rng = np.random.default_rng(1)
    src = rng.normal(size=(30, 3))
    r = rotation(np.array([1.0, -0.5, 0.3]), 0.7)
    dst = src @ r.T + [1.0, 2.0, -3.0]
    got_r, got_t = fit_rigid(src, dst)
    assert np.allclose(got_r, r) and np.allclose(got_t, [1.0, 2.0, -3.0])
    with pytest.raises(InputError, match="at least"):
        fit_rigid(src[:2], dst[:2])


def test_aligned_errors_vanish_for_a_rigidly_moved_estimate() -> None:
    gt_poses = spiral()
    moved = np.eye(4)
    moved[:3, :3] = rotation(np.array([0.0, 0.0, 1.0]), 0.4)
    moved[:3, 3] = [5.0, -2.0, 0.0]
    gt = trajectory_from_matrices(stamps(40), gt_poses)
    est = trajectory_from_matrices(stamps(40), moved @ gt_poses)
    result = evaluate(gt, est, alignments=("none", "se3", "se2"))
    raw, se3, se2 = result.accuracy
    assert raw.position_3d_m.rmse > 1.0
    assert raw.yaw_rad.mean == pytest.approx(0.4, abs=1e-9)
    assert se3.position_3d_m.max < 1e-9 and se3.rotation_rad.max < 1e-6
    assert se2.position_planar_m.max < 1e-9 and se2.yaw_rad.max < 1e-6
    assert result.failure_ratio == 0.0 and result.failure_time_s.count == 0


def test_sim3_alignment_removes_a_scale_error_that_se3_cannot() -> None:
    gt_poses = spiral()
    moved = np.eye(4)
    moved[:3, :3] = rotation(np.array([0.3, 0.0, 1.0]), -0.6)
    moved[:3, 3] = [1.0, 4.0, -0.5]
    est_poses = gt_poses.copy()
    est_poses[:, :3, 3] *= 1.05  # a trajectory 5 % too long, as a stereo depth bias gives
    est_poses = moved @ est_poses
    gt = trajectory_from_matrices(stamps(40), gt_poses)
    est = trajectory_from_matrices(stamps(40), est_poses)
    se3, sim3 = evaluate(gt, est, alignments=("se3", "sim3")).accuracy
    assert se3.position_3d_m.rmse > 0.05
    assert sim3.position_3d_m.max < 1e-9 and sim3.rotation_rad.max < 1e-6
    assert sim3.scale == pytest.approx(1 / 1.05) and se3.scale == 1.0


def test_position_noise_statistics() -> None:
    gt_poses = spiral(4)
    est_poses = gt_poses.copy()
    offsets = np.array([[0.1, 0, 0], [0, 0.2, 0], [0, 0, 0.3], [0.0, 0.0, 0.0]])
    est_poses[:, :3, 3] += offsets
    result = evaluate(
        trajectory_from_matrices(stamps(4), gt_poses),
        trajectory_from_matrices(stamps(4), est_poses),
    )
    (raw,) = result.accuracy
    assert raw.position_3d_m.max == pytest.approx(0.3)
    assert raw.position_3d_m.mean == pytest.approx(0.15)
    assert raw.position_3d_m.rmse == pytest.approx(math.sqrt((0.01 + 0.04 + 0.09) / 4))
    assert raw.position_planar_m.max == pytest.approx(0.2)


def test_failures_ratio_and_time() -> None:
    n = 20
    gt = trajectory_from_matrices(stamps(n), spiral(n))
    keep = np.ones(n, dtype=bool)
    keep[[3, 4, 5, 10, 19]] = False  # episodes: 3-5 (ends at 6), 10 (ends at 11), 19 (open)
    est = trajectory_from_matrices(stamps(n)[keep] + 3_000_000, spiral(n)[keep])
    result = evaluate(gt, est)
    assert result.tries == 20 and result.localized == 15
    assert result.failure_ratio == pytest.approx(0.25)
    assert result.failure_time_s.count == 3
    assert result.failure_time_s.max == pytest.approx(0.3)
    assert result.failure_time_s.mean == pytest.approx((0.3 + 0.1 + 0.0) / 3)


def test_failure_times_direct() -> None:
    t = np.array([0, 1, 2, 3], dtype=np.int64) * 1_000_000_000
    assert failure_times_s(t, np.array([True, False, True, True])).tolist() == [1.0]
    assert failure_times_s(t, np.array([False, False, False, False])).tolist() == [3.0]


def test_associate_respects_tolerance_and_uniqueness() -> None:
    gt = np.array([0, 100, 200, 300], dtype=np.int64)
    est = np.array([5, 102, 104, 260], dtype=np.int64)
    assert associate(gt, est, max_dt_ns=10).tolist() == [0, 1, -1, -1]
    assert associate(gt, np.zeros(0, np.int64), max_dt_ns=10).tolist() == [-1, -1, -1, -1]


def test_error_stats_of_empty_is_nan() -> None:
    stats = ErrorStats.of(np.zeros(0))
    assert stats.count == 0 and math.isnan(stats.rmse)


def test_kitti_poses_with_times_and_mount(tmp_path: Path) -> None:
    lines = [
        "1 0 0 0 0 1 0 0 0 0 1 0",
        "1 0 0 0.5 0 1 0 0 0 0 1 2.0",
    ]
    (tmp_path / "poses.txt").write_text("\n".join(lines) + "\n")
    (tmp_path / "times.txt").write_text("0.0\n0.103\n")
    mount = np.eye(4)
    mount[:3, :3] = [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]
    traj = read_kitti_poses(tmp_path / "poses.txt", camera_mount=mount)
    assert traj.stamps_ns.tolist() == [0, 103_000_000]
    # camera moved 2 m along z (forward) and 0.5 m along x (right): base x +2, y -0.5
    assert np.allclose(traj.positions()[1], [2.0, -0.5, 0.0])
    auto = read_trajectory(tmp_path / "poses.txt")
    assert np.allclose(auto.positions()[1], [0.5, 0.0, 2.0])
    (tmp_path / "times.txt").write_text("0.0\n")
    with pytest.raises(InputError, match="2 poses for 1 stamps"):
        read_kitti_poses(tmp_path / "poses.txt")
    (tmp_path / "bad.txt").write_text("1 0 0\n")
    with pytest.raises(InputError, match=r"bad.txt:1"):
        read_kitti_poses(tmp_path / "bad.txt")


def test_read_trajectory_tum(tmp_path: Path) -> None:
    traj = trajectory_from_matrices(stamps(5), spiral(5))
    write_tum(tmp_path / "a.tum", traj)
    back = read_trajectory(tmp_path / "a.tum")
    assert isinstance(back, Trajectory)
    assert np.allclose(to_matrices(back), spiral(5), atol=1e-6)


def test_eval_cli_tables_and_json(tmp_path: Path) -> None:
    import json

    from click.testing import CliRunner

    from robotstack.cli.eval import eval_command

    n = 30
    gt_poses = spiral(n)
    est_poses = gt_poses.copy()
    est_poses[:, :3, 3] += [0.05, 0.0, 0.0]
    keep = np.ones(n, dtype=bool)
    keep[10:13] = False
    write_tum(tmp_path / "gt.tum", trajectory_from_matrices(stamps(n), gt_poses))
    write_tum(tmp_path / "est.tum", trajectory_from_matrices(stamps(n)[keep], est_poses[keep]))
    runner = CliRunner()
    args = ["--gt", str(tmp_path / "gt.tum"), "--est", str(tmp_path / "est.tum"), "--align"]
    result = runner.invoke(eval_command, args)
    assert result.exit_code == 0, result.output
    assert "position 3D [m]" in result.output and "failure ratio" in result.output
    result = runner.invoke(eval_command, [*args, "--json"])
    metrics = json.loads(result.output)
    assert metrics["tries"] == 30 and metrics["localized"] == 27
    assert metrics["accuracy"]["none"]["position_3d_m"]["rmse"] == pytest.approx(0.05, abs=1e-6)
    assert metrics["accuracy"]["se3"]["position_3d_m"]["rmse"] < 1e-6
    assert metrics["failure_time_s"]["max"] == pytest.approx(0.3)
    assert metrics["accuracy"]["sim3"]["position_3d_m"]["rmse"] < 1e-6
    result = runner.invoke(eval_command, [*args, "--json", "--frames", "0:10"])
    no_failures = json.loads(result.output)
    assert no_failures["failure_ratio"] == 0.0
    # no failure episode: the failure-time figures have no value, written as JSON null, not NaN
    assert "NaN" not in result.output and no_failures["failure_time_s"]["max"] is None


def test_frame_slices() -> None:
    import click

    from robotstack.cli.localize import parse_frames
    from robotstack.runtime.stream_localization import wanted

    odd = parse_frames("1::2")
    assert [i for i in range(8) if wanted(i, odd)] == [1, 3, 5, 7]
    assert [i for i in range(8) if wanted(i, parse_frames("2:6"))] == [2, 3, 4, 5]
    assert all(wanted(i, parse_frames(None)) for i in range(5))
    with pytest.raises(click.BadParameter):
        parse_frames("1:2:0")
    with pytest.raises(click.BadParameter):
        parse_frames("a:b")
