"""Planar pose graph of loop closing: a loop edge pulls a drifted keyframe chain back, spread
along the graph's edges (a chain, or a tree with extra covisibility edges as the essential
graph); without loops nothing moves; bad or disconnected edges and settings are refused."""

from __future__ import annotations

import numpy as np
import pytest

from robotstack.errors import ConfigError, InputError
from robotstack.geometry import wrap_angles
from robotstack.localizers.visual.loop_closing import (
    LoopConfig,
    LoopEdge,
    optimize_pose_graph,
    relative,
)


def _circle(n: int, radius_m: float, yaw_bias_rad: float = 0.0) -> np.ndarray:
    """(n, 3) poses around a circle starting at the origin heading +x; every step's heading
    change is off by ``yaw_bias_rad`` (a drifting chain)."""
    poses = np.zeros((n, 3))
    step = 2.0 * np.pi * radius_m / n
    turn = 2.0 * np.pi / n + yaw_bias_rad
    for i in range(1, n):
        x, y, yaw = poses[i - 1]
        mid = yaw + turn / 2.0
        poses[i] = (x + step * np.cos(mid), y + step * np.sin(mid), yaw + turn)
    poses[:, 2] = wrap_angles(poses[:, 2])
    return poses


def _chain(n: int) -> np.ndarray:
    return np.column_stack([np.arange(n - 1), np.arange(1, n)])


def _error(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1])


def test_loop_edge_corrects_a_drifted_chain() -> None:
    truth = _circle(60, 4.0)
    drifted = _circle(60, 4.0, yaw_bias_rad=0.004)
    before = _error(drifted, truth)
    assert before.max() > 0.5  # the chain ends far from where it began
    # the last keyframe, seen against the first one's points, lies where the truth says
    motion = relative(truth, np.array([0]), np.array([59]))[0]
    loop = LoopEdge(0, 59, (float(motion[0]), float(motion[1]), float(motion[2])))
    corrected = optimize_pose_graph(drifted, _chain(60), [loop], LoopConfig())
    after = _error(corrected, truth)
    assert after[0] == 0.0  # node 0 carries the map frame
    assert after[-1] < 0.05
    assert after.max() < 0.35 * before.max()
    # consecutive steps keep their length (the correction is a bend, not a stretch)
    steps = np.hypot(*np.diff(corrected[:, :2], axis=0).T)
    np.testing.assert_allclose(steps, steps.mean(), rtol=0.05)


def test_essential_graph_spreads_the_correction_too() -> None:
    """A tree that branches (every odd keyframe hangs from the even one before it, the even
    ones form the chain) plus covisibility edges between the odd neighbours: the correction
    reaches every node and keeps the local shape."""
    truth = _circle(60, 4.0)
    drifted = _circle(60, 4.0, yaw_bias_rad=0.004)
    even = np.arange(0, 58, 2)
    tree = np.vstack(
        [
            np.column_stack([even, even + 2]),
            np.column_stack([np.arange(0, 60, 2), np.arange(1, 60, 2)]),
        ]
    )
    covisible = np.column_stack([np.arange(1, 57, 2), np.arange(3, 59, 2)])
    motion = relative(truth, np.array([0]), np.array([58]))[0]
    loop = LoopEdge(0, 58, (float(motion[0]), float(motion[1]), float(motion[2])))
    before = _error(drifted, truth)
    corrected = optimize_pose_graph(drifted, np.vstack([tree, covisible]), [loop], LoopConfig())
    after = _error(corrected, truth)
    assert after[58] < 0.05 and after[59] < 0.1  # the leaf after the loop node follows it
    assert after.max() < 0.35 * before.max()
    local = relative(corrected, np.arange(59), np.arange(1, 60))
    np.testing.assert_allclose(
        local[:, :2], relative(drifted, np.arange(59), np.arange(1, 60))[:, :2], atol=0.01
    )


def test_without_loops_nothing_moves() -> None:
    poses = _circle(10, 2.0, 0.01)
    np.testing.assert_array_equal(optimize_pose_graph(poses, _chain(10), [], LoopConfig()), poses)


def test_bad_edges_and_settings_are_refused() -> None:
    poses = _circle(10, 2.0)
    loop = [LoopEdge(0, 9, (0.0, 0.0, 0.0))]
    with pytest.raises(InputError, match=r"outside 0\.\.9"):
        optimize_pose_graph(poses, _chain(10), [LoopEdge(0, 12, (0.0, 0.0, 0.0))], LoopConfig())
    with pytest.raises(InputError, match=r"\(K, 3\)"):
        optimize_pose_graph(poses[:, :2], _chain(10), loop, LoopConfig())
    with pytest.raises(InputError, match=r"edges: edges must join two distinct nodes of 0\.\.9"):
        optimize_pose_graph(poses, np.vstack([_chain(10), [[3, 3]]]), loop, LoopConfig())
    with pytest.raises(InputError, match=r"edges: .* in 2 parts"):
        # nodes 5..9 hang from nothing: the loop edge 0-3 does not bridge the cut at 4-5
        cut = np.delete(_chain(10), 4, axis=0)
        optimize_pose_graph(poses, cut, [LoopEdge(0, 3, (0.0, 0.0, 0.0))], LoopConfig())
    with pytest.raises(ConfigError, match="min_rank_gap"):
        LoopConfig(min_rank_gap=1)
