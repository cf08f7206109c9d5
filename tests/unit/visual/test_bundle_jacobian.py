"""Analytic Jacobians of bundle adjustment and of the pose graph agree with finite differences,
and the solver with them reaches the cost that scipy's finite-difference Jacobian reaches."""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares
from test_bundle import CALIB, SCALE, _perturb, _scene

from robotstack.localizers.visual.bundle import (
    Observations,
    PoseFactors,
    _Layout,
    _layout,
    _Problem,
    _State,
    bundle_adjust,
)
from robotstack.localizers.visual.loop_closing import relative, relative_jacobians
from robotstack.localizers.visual.model import default_camera_mount


def _problem_of(
    obs: Observations, fixed: np.ndarray, layout: _Layout, factors: PoseFactors | None
) -> _Problem:
    return _Problem(
        obs,
        calibration=CALIB,
        scale_factor=SCALE,
        factors=factors,
        fixed_cameras=fixed,
        layout=layout,
    )


def _problem(
    rng: np.random.Generator, fixed: np.ndarray, with_factors: bool
) -> tuple[_Problem, _State, np.ndarray]:
    T_true, pts_true, obs = _scene(rng, n_cam=len(fixed), n_pt=40)
    T0, pts0 = _perturb(rng, T_true, pts_true)
    fixed_points = np.zeros(len(pts0), dtype=bool)
    fixed_points[:5] = True
    n = len(fixed)
    # any rigid mount exercises the chain rule of the base_link priors
    factors = (
        PoseFactors(
            T_base_cam=default_camera_mount(1.0),
            floor_z_m=0.3,
            floor_sigma_m=0.01,
            odom_first=np.arange(n - 1),
            odom_second=np.arange(1, n),
            odom_motion=rng.normal(0.0, 0.3, (n - 1, 3)),
            odom_sigma=np.full((n - 1, 3), 0.05),
        )
        if with_factors
        else None
    )
    layout = _layout(fixed, fixed_points)
    problem = _problem_of(obs, fixed, layout, factors)
    state = _State.of(T0, pts0)
    # away from the start: the rotation increments are not zero, so the left Jacobian counts
    x = state.params(layout) + rng.normal(0.0, 0.05, layout.n_params)
    return problem, state, x


def _numeric(problem: _Problem, state: _State, x: np.ndarray, step: float = 1e-6) -> np.ndarray:
    cols = []
    for i in range(len(x)):
        up, down = x.copy(), x.copy()
        up[i] += step
        down[i] -= step
        r_up = problem.residuals(state.moved(up, problem.layout))
        r_down = problem.residuals(state.moved(down, problem.layout))
        cols.append((r_up - r_down) / (2.0 * step))
    return np.column_stack(cols)


def test_bundle_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(11)
    fixed = np.array([True, False, False, True, False])
    problem, state, x = _problem(rng, fixed, with_factors=True)
    n_rows = problem.n_reproj + problem.n_prior
    assert problem.n_prior == 3 * 3 + 3 * 4  # 3 free floors, 4 odometry factors
    weights = rng.uniform(0.5, 1.0, n_rows)
    analytic = problem.jacobian(state, x, weights).toarray()
    numeric = _numeric(problem, state, x) * weights[:, None]
    scale = np.abs(numeric).max()
    # stereo rows (u_r), mono rows (u, v), floor and odometry rows: each block on its own
    blocks = {
        "u, v": slice(0, 2 * len(problem.obs)),
        "u_r": slice(2 * len(problem.obs), problem.n_reproj),
        "priors": slice(problem.n_reproj, n_rows),
    }
    for name, rows in blocks.items():
        assert np.abs(numeric[rows]).max() > 1.0, name  # the block is exercised
        np.testing.assert_allclose(analytic[rows], numeric[rows], atol=1e-6 * scale, err_msg=name)


def test_solution_matches_scipys_finite_difference_solve() -> None:
    """Same problem, same Huber reweighting: the analytic solve reaches the cost that a
    finite-difference least-squares solve of the same residuals reaches."""
    rng = np.random.default_rng(3)
    T_true, pts_true, obs = _scene(rng, n_cam=4, n_pt=120)
    T0, pts0 = _perturb(rng, T_true, pts_true)
    fixed = np.array([True, False, False, False])
    result = bundle_adjust(
        T0,
        pts0,
        obs,
        calibration=CALIB,
        scale_factor=SCALE,
        fixed_cameras=fixed,
        max_evaluations=100,
        robust_rounds=1,
    )
    layout = _layout(fixed, np.zeros(len(pts0), dtype=bool))
    problem = _problem_of(obs, fixed, layout, None)
    start = _State.of(T0, pts0)
    _, weights = problem.huber(start)
    reference = least_squares(
        lambda x: problem.residuals(start.moved(x, layout)) * weights,
        start.params(layout),
        method="trf",
        x_scale="jac",
        ftol=1e-10,
    )
    reference_cost, _ = problem.huber(start.moved(reference.x, layout))
    assert result.final_cost < 0.01 * result.initial_cost
    assert abs(result.final_cost - reference_cost) < 1e-3 * reference_cost


def test_relative_jacobians_match_finite_differences() -> None:
    rng = np.random.default_rng(2)
    poses = np.column_stack([rng.normal(0, 3, (6, 2)), rng.uniform(-3, 3, 6)])
    first, second = np.array([0, 1, 2]), np.array([3, 5, 4])  # each node in one edge
    Ja, Jb = relative_jacobians(poses, first, second)
    step = 1e-6
    for node_of, J in ((first, Ja), (second, Jb)):
        for k in range(3):
            up, down = poses.copy(), poses.copy()
            up[node_of, k] += step
            down[node_of, k] -= step
            numeric = (relative(up, first, second) - relative(down, first, second)) / (2 * step)
            np.testing.assert_allclose(J[:, :, k], numeric, atol=1e-6)


def test_observations_without_free_parameters_leave_the_problem_unchanged() -> None:
    rng = np.random.default_rng(4)
    T_true, pts_true, obs = _scene(rng, n_cam=2, n_pt=30)
    result = bundle_adjust(
        T_true,
        pts_true,
        obs,
        calibration=CALIB,
        scale_factor=SCALE,
        fixed_cameras=np.array([True, True]),
        fixed_points=np.ones(len(pts_true), dtype=bool),
    )
    np.testing.assert_array_equal(result.T_cam_map, T_true)
    assert result.n_evaluations == 0
