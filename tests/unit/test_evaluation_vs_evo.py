"""``robotstack.evaluation.accuracy`` against evo (the field's trajectory evaluation, GPL-3.0)
as an oracle: the same absolute pose errors after no, rigid and similarity alignment.

evo is not a dependency of robotstack (Apache-2.0): ``.ci/run`` installs it beside the test
extra for this test only, and the test skips where it is absent."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from robotstack.evaluation import accuracy

evo_trajectory = pytest.importorskip("evo.core.trajectory", reason="evo (GPL oracle) not installed")
evo_metrics = pytest.importorskip("evo.core.metrics")


def _trajectories(seed: int, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """A wavy 3D ground truth (N, 4, 4) and a noisy estimate in another frame and scale."""
    rng = np.random.default_rng(seed)
    n = 200
    t = np.linspace(0.0, 20.0, n)
    gt = np.tile(np.eye(4), (n, 1, 1))
    gt[:, :3, :3] = Rotation.from_euler(
        "zyx", np.column_stack([0.3 * t, 0.05 * np.sin(t), 0.03 * np.cos(0.5 * t)])
    ).as_matrix()
    gt[:, :3, 3] = np.column_stack([np.cos(0.3 * t) * 5, np.sin(0.3 * t) * 5, 0.1 * np.sin(t)])
    offset = np.eye(4)
    offset[:3, :3] = Rotation.from_rotvec([0.1, -0.2, 1.0]).as_matrix()
    offset[:3, 3] = [3.0, -1.0, 0.5]
    est = offset @ gt
    est[:, :3, 3] *= scale
    est[:, :3, 3] += rng.normal(0.0, 0.05, (n, 3))
    jitter = Rotation.from_rotvec(rng.normal(0.0, 0.01, (n, 3))).as_matrix()
    est[:, :3, :3] = jitter @ est[:, :3, :3]
    return gt, est


def _evo_ape(gt: np.ndarray, est: np.ndarray, alignment: str, relation: object) -> float:
    stamps = np.arange(len(gt), dtype=np.float64)
    ref = evo_trajectory.PoseTrajectory3D(poses_se3=list(gt), timestamps=stamps)
    traj = evo_trajectory.PoseTrajectory3D(poses_se3=list(est), timestamps=stamps)
    if alignment != "none":
        traj.align(ref, correct_scale=alignment == "sim3")
    ape = evo_metrics.APE(relation)
    ape.process_data((ref, traj))
    return float(ape.get_statistic(evo_metrics.StatisticsType.rmse))


@pytest.mark.parametrize(("alignment", "scale"), [("none", 1.0), ("se3", 1.0), ("sim3", 0.95)])
def test_ape_matches_evo(alignment: str, scale: float) -> None:
    gt, est = _trajectories(seed=7, scale=scale)
    ours = accuracy(gt, est, alignment)
    position = _evo_ape(gt, est, alignment, evo_metrics.PoseRelation.translation_part)
    rotation = _evo_ape(gt, est, alignment, evo_metrics.PoseRelation.rotation_angle_rad)
    assert ours.position_3d_m.rmse == pytest.approx(position, rel=1e-9, abs=1e-12)
    assert ours.rotation_rad.rmse == pytest.approx(rotation, rel=1e-9, abs=1e-12)
    if alignment != "none":  # the alignment did something: far below the raw error
        assert ours.position_3d_m.rmse < 0.2 < accuracy(gt, est, "none").position_3d_m.rmse
