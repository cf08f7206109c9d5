"""Running the selector over recorded steps and collecting what it did."""

from __future__ import annotations

import itertools
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field

from robotstack.geometry import Pose2D
from robotstack.selection.selector import MapSelector, SelectionResult
from robotstack.selection.steps import Step
from robotstack.selection.trace import SelectionStatus, StepTrace
from robotstack.tum import Trajectory


@dataclass(frozen=True)
class OfflineRun:
    """The steps given to the selector and its result at each, in order."""

    map_names: tuple[str, ...]
    steps: list[Step] = field(repr=False)
    results: list[SelectionResult] = field(repr=False)

    @property
    def traces(self) -> list[StepTrace]:
        """The per-step trace records."""
        return [r.trace for r in self.results]

    def selected_trajectory(self) -> Trajectory:
        """The selected estimates with their own stamps and poses (frame: the maps' common
        frame), each once: a step whose selected estimate is not newer than the last one
        written adds nothing (the step stamps are in the trace)."""
        stamps: list[int] = []
        poses: list[Pose2D] = []
        for result in self.results:
            estimate = result.estimate
            if estimate is None or estimate.pose is None:
                continue
            if not stamps or estimate.stamp_ns > stamps[-1]:
                stamps.append(estimate.stamp_ns)
                poses.append(estimate.pose)
        return Trajectory.from_poses2d(stamps, poses)

    def selected_share(self) -> float:
        """Share (0 to 1) of the steps' time span that has a selected pose: each step holds
        until the next one; 0 for fewer than two steps."""
        if len(self.results) < 2:
            return 0.0
        stamps = [r.stamp_ns for r in self.results]
        covered = sum(
            b - a
            for (a, b), r in zip(itertools.pairwise(stamps), self.results, strict=False)
            if r.ok
        )
        return covered / (stamps[-1] - stamps[0])

    def status_counts(self) -> dict[SelectionStatus, int]:
        """Number of steps per outcome (every status listed)."""
        counts = Counter(r.status for r in self.results)
        return {status: counts.get(status, 0) for status in SelectionStatus}

    def selection_counts(self) -> dict[str, int]:
        """Number of steps each map was selected (every map listed)."""
        counts = Counter(r.selected for r in self.results if r.selected is not None)
        return {name: counts.get(name, 0) for name in self.map_names}

    def switches(self) -> int:
        """How often the selected map changed between consecutive SELECTED steps."""
        chosen = [r.selected for r in self.results if r.selected is not None]
        return sum(1 for a, b in itertools.pairwise(chosen) if a != b)

    def exclusions(self) -> dict[str, int]:
        """How often each map went from valid to invalid between steps (every map starts valid)."""
        counts = dict.fromkeys(self.map_names, 0)
        previous = dict.fromkeys(self.map_names, True)
        for result in self.results:
            for name, m in result.trace.maps.items():
                counts[name] += previous[name] and not m.valid
                previous[name] = m.valid
        return counts


def run_offline(steps: Iterable[Step], selector: MapSelector) -> OfflineRun:
    """Feed every step to ``selector`` (which is reset first) and keep the results."""
    selector.reset()
    kept: list[Step] = []
    results: list[SelectionResult] = []
    for step in steps:
        kept.append(step)
        results.append(selector.step(step.stamp_ns, step.maps, step.odom))
    return OfflineRun(selector.map_names, kept, results)
