"""Loop closing for the stereo mapper: a planar pose graph over the keyframes.

When the route comes back to a place mapped much earlier, the mapper's loop closer
(:mod:`.loop_closer`) places a keyframe against the old keyframes' map points (PnP and
refinement): that pose, expressed relative to the old keyframe, is a *loop edge*. The drift
accumulated in between shows as the disagreement between the loop edge and the keyframe poses.
:func:`optimize_pose_graph` spreads it over ORB-SLAM2's essential graph: nodes are the
keyframes' planar base_link poses (x, y, yaw; the map is on one floor), edges are the relative
planar motions, as the map has them, along the spanning tree and between keyframes sharing at
least ``LoopConfig.essential_min_shared`` points (:meth:`.map_store.MapStore.essential_edges`;
standard deviation growing with the distance, so the correction is distributed by distance
travelled), and the loop edges (tight). The first keyframe is fixed (it carries the map frame).
Solved by ``scipy.optimize.least_squares`` with the analytic sparse Jacobian
(:func:`relative_jacobians`).

Units: metres, radians. Poses are ``(x, y, yaw)`` of base_link in the map frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from robotstack.errors import InputError
from robotstack.geometry import wrap_angles
from robotstack.ranges import COUNT, NON_NEGATIVE, POSITIVE, Range, check_fields

#: The range of each numeric field.
_RANGES = {
    "min_rank_gap": Range(2, integer=True),
    "covisible_min_shared": COUNT,
    "min_place_score": COUNT,
    "consistency_keyframes": Range(0, integer=True),
    "max_distance_m": POSITIVE,
    "max_angle_rad": POSITIVE,
    "min_inliers": Range(10, integer=True),
    "essential_min_shared": COUNT,
    "chain_sigma_m": POSITIVE,
    "chain_sigma_rad": POSITIVE,
    "chain_sigma_fraction": NON_NEGATIVE,
    "loop_sigma_m": POSITIVE,
    "loop_sigma_rad": POSITIVE,
}


@dataclass(frozen=True)
class LoopConfig:
    """Settings of loop detection (in :class:`~.loop_closer.LoopCloser`) and of the pose graph.

    - ``min_rank_gap``: a loop candidate is at least this many keyframes older than the
      keyframe closing the loop (the recent ones are its local map already).
    - ``covisible_min_shared``, ``min_place_score``, ``consistency_keyframes``: loop detection
      (:mod:`.loop_detection`): the covisible keyframes whose place scores set the threshold
      share at least this many points (ORB-SLAM2: 15); the threshold is at least
      ``min_place_score``; a candidate group must be consistent over this many keyframes
      (ORB-SLAM2: 3).
    - ``min_inliers``: inliers of the PnP + refinement against the old keyframes' points that
      accept a loop edge.
    - ``max_distance_m`` / ``max_angle_rad``: a verified loop may move the keyframe at most this
      far from its present pose (the drift it corrects); a larger jump is refused.
    - ``essential_min_shared``: keyframes sharing at least this many points are linked in the
      pose graph besides the spanning tree (ORB-SLAM2: 100).
    - ``chain_sigma_m`` + ``chain_sigma_fraction`` × distance (x, y) and ``chain_sigma_rad`` +
      ``chain_sigma_fraction`` × |dyaw| (yaw): standard deviations of the essential graph's
      edges; ``loop_sigma_m`` / ``loop_sigma_rad``: of a loop edge.
    """

    min_rank_gap: int = 20
    covisible_min_shared: int = 15
    min_place_score: int = 15
    consistency_keyframes: int = 3
    min_inliers: int = 50
    max_distance_m: float = 2.0
    max_angle_rad: float = 0.6
    essential_min_shared: int = 100
    chain_sigma_m: float = 0.005
    chain_sigma_rad: float = 0.002
    chain_sigma_fraction: float = 0.02
    loop_sigma_m: float = 0.02
    loop_sigma_rad: float = 0.01

    def __post_init__(self) -> None:
        check_fields(self, _RANGES)


@dataclass(frozen=True)
class LoopEdge:
    """A loop edge: base_link of keyframe ``second`` lies at ``motion`` (dx m, dy m, dyaw rad)
    in the base_link frame of keyframe ``first`` (node indices of the pose graph)."""

    first: int
    second: int
    motion: tuple[float, float, float]


def relative(
    poses: NDArray[np.float64], first: NDArray[np.intp], second: NDArray[np.intp]
) -> NDArray[np.float64]:
    """(E, 3) planar motion of ``poses[second]`` in the frame of ``poses[first]`` ((K, 3) x, y,
    yaw)."""
    a, b = poses[first], poses[second]
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    return np.column_stack([c * dx + s * dy, -s * dx + c * dy, wrap_angles(b[:, 2] - a[:, 2])])


def relative_jacobians(
    poses: NDArray[np.float64], first: NDArray[np.intp], second: NDArray[np.intp]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(E, 3, 3) derivatives of :func:`relative` by ``poses[first]`` and by ``poses[second]``
    (rows dx, dy, dyaw; columns x, y, yaw)."""
    a, b = poses[first], poses[second]
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    Jb = np.zeros((len(a), 3, 3))
    Jb[:, 0, 0], Jb[:, 0, 1] = c, s
    Jb[:, 1, 0], Jb[:, 1, 1] = -s, c
    Jb[:, 2, 2] = 1.0
    Ja = -Jb
    Ja[:, 0, 2] = -s * dx + c * dy
    Ja[:, 1, 2] = -c * dx - s * dy
    return Ja, Jb


@dataclass(frozen=True)
class PoseGraph:
    """Edges of the planar pose graph (E of them): base_link of node ``second[e]`` lies at
    ``measured[e]`` (dx m, dy m, dyaw rad) in the frame of node ``first[e]``, with standard
    deviations ``sigma[e]`` (3 each). Node 0 is fixed."""

    first: NDArray[np.intp]
    second: NDArray[np.intp]
    measured: NDArray[np.float64]
    sigma: NDArray[np.float64]

    def residuals(self, poses: NDArray[np.float64]) -> NDArray[np.float64]:
        """(E, 3) whitened residuals of the edges at ``poses`` ((K, 3) x, y, yaw)."""
        diff = relative(poses, self.first, self.second) - self.measured
        diff[:, 2] = wrap_angles(diff[:, 2])
        return np.asarray(diff / self.sigma)


def pose_graph(
    poses: NDArray[np.float64],
    edges: NDArray[np.intp],
    loops: list[LoopEdge],
    config: LoopConfig,
) -> PoseGraph:
    """The graph of :func:`optimize_pose_graph`: the ``edges`` ((E, 2) node pairs) with the
    relative motions of ``poses`` ((K, 3) x, y, yaw) as they are now, then the ``loops``.
    Every node must be tied to node 0 by them."""
    n = len(poses)
    edges = np.asarray(edges, dtype=np.intp).reshape(-1, 2)
    if np.any((edges < 0) | (edges >= n)) or np.any(edges[:, 0] == edges[:, 1]):
        raise InputError(f"edges must join two distinct nodes of 0..{n - 1}", field="edges")
    for edge in loops:
        if not (0 <= edge.first < n and 0 <= edge.second < n and edge.first != edge.second):
            raise InputError(f"loop edge {edge} names a node outside 0..{n - 1}", field="loops")
    pairs = np.vstack([edges, np.array([(e.first, e.second) for e in loops]).reshape(-1, 2)])
    adjacency = csr_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    n_parts, _ = connected_components(adjacency, directed=False)
    if n_parts > 1:
        raise InputError(
            f"the edges leave the graph in {n_parts} parts (every node needs a path to node 0)",
            field="edges",
        )
    motion = relative(poses, edges[:, 0], edges[:, 1])
    distance = np.hypot(motion[:, 0], motion[:, 1])
    edge_xy = config.chain_sigma_m + config.chain_sigma_fraction * distance
    edge_yaw = config.chain_sigma_rad + config.chain_sigma_fraction * np.abs(motion[:, 2])
    loop_sigma = [config.loop_sigma_m, config.loop_sigma_m, config.loop_sigma_rad]
    return PoseGraph(
        first=np.concatenate([edges[:, 0], [e.first for e in loops]]).astype(np.intp),
        second=np.concatenate([edges[:, 1], [e.second for e in loops]]).astype(np.intp),
        measured=np.vstack([motion, np.array([e.motion for e in loops], dtype=np.float64)]),
        sigma=np.vstack(
            [np.column_stack([edge_xy, edge_xy, edge_yaw]), np.tile(loop_sigma, (len(loops), 1))]
        ),
    )


def optimize_pose_graph(
    poses: NDArray[np.float64],
    edges: NDArray[np.intp],
    loops: list[LoopEdge],
    config: LoopConfig,
) -> NDArray[np.float64]:
    """The keyframe poses ``poses`` ((K, 3) x, y, yaw), tied by ``edges`` ((E, 2) node pairs:
    the essential graph), corrected to agree with the ``loops`` (see the module docstring);
    node 0 is fixed. Without loops, ``poses``."""
    poses = np.asarray(poses, dtype=np.float64)
    n = len(poses)
    if poses.ndim != 2 or poses.shape[1] != 3:
        raise InputError(f"poses must be (K, 3), got {poses.shape}", field="poses")
    if not loops or n < 2:
        return poses.copy()
    graph = pose_graph(poses, edges, loops, config)
    first, second = graph.first, graph.second

    def unpack(x: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.vstack([poses[:1], x.reshape(-1, 3)])

    scale = 1.0 / graph.sigma[:, :, None]
    rows = np.repeat(np.arange(3 * len(first)).reshape(-1, 3, 1), 3, axis=2)

    def jacobian(x: NDArray[np.float64]) -> csr_matrix:
        Ja, Jb = relative_jacobians(unpack(x), first, second)
        data, r, c = [], [], []
        for node, J in ((first, Ja), (second, Jb)):
            free = node > 0  # node 0 is fixed
            col = 3 * (node[free] - 1)[:, None, None] + np.arange(3)[None, None, :]
            data.append((J * scale)[free].ravel())
            r.append(rows[free].ravel())
            c.append(np.broadcast_to(col, (int(free.sum()), 3, 3)).ravel())
        return csr_matrix(
            (np.concatenate(data), (np.concatenate(r), np.concatenate(c))),
            shape=(3 * len(first), 3 * (n - 1)),
        )

    result = least_squares(
        lambda x: graph.residuals(unpack(x)).ravel(),
        poses[1:].ravel(),
        jac=jacobian,
        method="trf",
        x_scale="jac",
    )
    out = unpack(result.x)
    out[:, 2] = wrap_angles(out[:, 2])
    return out
