"""A per-frame budget of relocalizations shared by the map localizers of one pipeline.

A relocalization (place retrieval, PnP RANSAC on several candidates) costs several times a
tracked frame. Each visual localizer throttles its own tries (``reloc_interval_s``), but lost
maps whose tries fall on the same frame add up, and that frame's selector step waits for all of
them. :class:`RelocalizationBudget` grants at most ``per_frame`` relocalizations per frame stamp,
round-robin: a map that asks is refused while another map that asked on the previous frame was
granted less recently (it asks again now, its try having been deferred). A refused map is LOST
for this frame with the reason stated and asks again on the next one: a deferral never yields
a pose. The maps in :attr:`RelocalizationBudget.exempt` (the runtime's worker puts there the
maps that tracked until this frame) are always granted: a map whose tracking just failed
relocalizes at once, never behind the maps that were lost already.

:class:`IdleGate` decides when the runtime's map process lets a lost map run at all: only while
no newer frame waits for its tracking maps (a relocalization try started then would delay that
frame's estimates by the whole try), unless the map has not run for :data:`RELOC_MAX_WAIT_NS` of
frame time (so a map process that is always behind still relocalizes its lost maps, at that
interval).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Protocol, runtime_checkable

#: Relocalizations per frame the runtime's worker allows across its maps.
RELOC_PER_FRAME = 1
#: Frame time (ns) a lost map waits at most for a frame with no newer one behind it.
RELOC_MAX_WAIT_NS = 500_000_000


@runtime_checkable
class PermitTaker(Protocol):
    """A localizer that asks a permit before each relocalization (the visual localizer)."""

    reloc_permit: Callable[[int], bool] | None


class RelocalizationBudget:
    """See the module docstring; ``per_frame`` >= 1. Single-threaded (one pipeline's maps)."""

    def __init__(self, per_frame: int = RELOC_PER_FRAME) -> None:
        if per_frame < 1:
            raise ValueError(f"per_frame must be >= 1, got {per_frame}")
        self.per_frame = per_frame
        self._stamp_ns: int | None = None
        self._used = 0
        self._asked: set[str] = set()
        self._asked_before: set[str] = set()
        self._granted_ns: dict[str, int] = {}
        self.granted = 0
        self.deferred = 0
        #: Maps that are always granted, uncounted (the maps that tracked until this frame:
        #: a map whose tracking just failed relocalizes at once, as without a budget).
        self.exempt: frozenset[str] = frozenset()

    def permit(self, name: str, stamp_ns: int) -> bool:
        """May map ``name`` relocalize on the frame stamped ``stamp_ns`` (ns)?"""
        if name in self.exempt:
            return True
        if stamp_ns != self._stamp_ns:
            self._asked_before, self._asked = self._asked, set()
            self._stamp_ns, self._used = stamp_ns, 0
        self._asked.add(name)
        mine = self._granted_ns.get(name, -1)
        turn_of_other = any(
            self._granted_ns.get(other, -1) < mine for other in self._asked_before - {name}
        )
        if self._used >= self.per_frame or turn_of_other:
            self.deferred += 1
            return False
        self._used += 1
        self._granted_ns[name] = stamp_ns
        self.granted += 1
        return True

    def install(self, localizers: Iterable[tuple[str, object]]) -> list[str]:
        """Give every :class:`PermitTaker` among ``(name, localizer)`` this budget; returns the
        names that take it."""
        names = []
        for name, localizer in localizers:
            if isinstance(localizer, PermitTaker):
                localizer.reloc_permit = _bound(self, name)
                names.append(name)
        return names


def _bound(budget: RelocalizationBudget, name: str) -> Callable[[int], bool]:
    def permit(stamp_ns: int) -> bool:
        return budget.permit(name, stamp_ns)

    return permit


class IdleGate:
    """See the module docstring; ``max_wait_ns`` > 0. Single-threaded (the map process)."""

    def __init__(self, max_wait_ns: int = RELOC_MAX_WAIT_NS) -> None:
        if max_wait_ns <= 0:
            raise ValueError(f"max_wait_ns must be > 0, got {max_wait_ns}")
        self.max_wait_ns = max_wait_ns
        self._ran_ns: dict[str, int] = {}
        #: Frames a lost map skipped because a newer frame was waiting.
        self.skipped = 0

    def allow(self, name: str, stamp_ns: int, *, newer_waiting: bool) -> bool:
        """May lost map ``name`` run on the frame stamped ``stamp_ns`` (ns), a newer frame
        waiting behind it or not?"""
        last = self._ran_ns.get(name)
        overdue = last is None or not 0 <= stamp_ns - last < self.max_wait_ns
        if newer_waiting and not overdue:
            self.skipped += 1
            return False
        self._ran_ns[name] = stamp_ns
        return True
