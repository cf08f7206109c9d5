"""Shared builders for the selector tests: a planar path, estimates and a stepping driver."""

from __future__ import annotations

from collections.abc import Mapping

from robotstack.estimate import ODOM_FRAME, PoseEstimate, Status
from robotstack.geometry import Pose2D
from robotstack.selection import MapSelector, SelectionResult, SelectorParams

STEP_NS = 100_000_000
#: Per-step motion of the reference path: 0.1 m forward, 0.03 rad left.
PATH_STEP = Pose2D(0.1, 0.0, 0.03)
#: Where the odometry frame lies in the map frame: any rigid transform will do.
ODOM_IN_MAP = Pose2D(3.0, -2.0, 1.2)


def path_pose(k: int, step: Pose2D = PATH_STEP) -> Pose2D:
    """Pose (map frame) after ``k`` constant steps from the origin."""
    pose = Pose2D.identity()
    for _ in range(k):
        pose = pose @ step
    return pose


def stamp(k: int) -> int:
    """Stamp (ns) of step ``k``."""
    return 1_000_000_000 + k * STEP_NS


def map_estimate(
    name: str, k: int, pose: Pose2D | None, status: Status = Status.OK
) -> PoseEstimate:
    """An estimate of map ``name`` at step ``k``."""
    return PoseEstimate(stamp(k), name, name, status, pose, error=None if pose else "lost")


def odom_estimate(k: int, pose_in_map: Pose2D) -> PoseEstimate:
    """Odometry at step ``k``: the true pose seen from the odometry frame."""
    return PoseEstimate(
        stamp(k), "odometry", ODOM_FRAME, Status.OK, pose_in_map.relative_to(ODOM_IN_MAP)
    )


class Driver:
    """Steps a selector along :func:`path_pose`, with per-map pose overrides."""

    def __init__(self, names: tuple[str, ...], params: SelectorParams) -> None:
        self.selector = MapSelector(names, params)
        self.names = names
        self.k = 0
        self.results: list[SelectionResult] = []

    def step(
        self,
        maps: Mapping[str, Pose2D | PoseEstimate | None] | None = None,
        *,
        odom: PoseEstimate | bool | None = True,
    ) -> SelectionResult:
        """One step; maps not in ``maps`` report the true pose, ``None`` leaves a map out."""
        truth = path_pose(self.k)
        estimates: dict[str, PoseEstimate] = {}
        overrides = dict(maps or {})
        for name in self.names:
            value = overrides.get(name, truth)
            if isinstance(value, PoseEstimate):
                estimates[name] = value
            elif value is not None:
                estimates[name] = map_estimate(name, self.k, value)
        if odom is True:
            odom_value: PoseEstimate | None = odom_estimate(self.k, truth)
        else:
            odom_value = odom if isinstance(odom, PoseEstimate) else None
        result = self.selector.step(stamp(self.k), estimates, odom_value)
        self.results.append(result)
        self.k += 1
        return result

    def run(self, n: int) -> list[SelectionResult]:
        """``n`` steps with every map on the true path."""
        return [self.step() for _ in range(n)]
