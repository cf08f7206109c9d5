"""Running the selector over recorded steps and collecting what it did."""

from __future__ import annotations

import itertools
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field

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
        """The selected pose at every SELECTED step (frame: the maps' common frame)."""
        chosen = [r for r in self.results if r.pose is not None]
        return Trajectory.from_poses2d(
            [r.stamp_ns for r in chosen], [r.pose for r in chosen if r.pose is not None]
        )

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
