"""The keyframes' spanning tree (ORB-SLAM2's ``KeyFrame`` parent and children).

Every keyframe but the root (the first: it carries the map frame) has one parent; the tree
connects all keyframes with the fewest edges, the strongest covisibility links. The map store
(:class:`.map_store.MapStore`) picks each keyframe's parent (the keyframe sharing most points
with it) and, when a keyframe is erased, :meth:`SpanningTree.remove` hands its children to new
parents as ORB-SLAM2's ``KeyFrame::SetBadFlag`` does: repeatedly, the child with the strongest
link to a keyframe already attached (the erased one's parent, or a child re-attached before)
moves there; children without any such link go to the erased keyframe's parent.

Nodes are keyframe ids (ints), no geometry here.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

from robotstack.errors import InputError


class SpanningTree:
    """Parents and children of keyframe ids; ``-1``: no parent (the root, a keyframe whose
    parent is not set yet, or a removed one)."""

    def __init__(self) -> None:
        self._parent: dict[int, int] = {}
        self._children: dict[int, set[int]] = {}

    def add(self, kf_id: int) -> None:
        """A new keyframe, without a parent yet."""
        if kf_id in self._parent:
            raise InputError(f"keyframe {kf_id} is in the tree already", field="kf_id")
        self._parent[kf_id] = -1
        self._children[kf_id] = set()

    def parent(self, kf_id: int) -> int:
        """The parent of ``kf_id`` (``-1``: none)."""
        return self._parent[kf_id]

    def children(self, kf_id: int) -> frozenset[int]:
        """The keyframes whose parent is ``kf_id``."""
        return frozenset(self._children[kf_id])

    def set_parent(self, kf_id: int, parent: int) -> None:
        """Attach ``kf_id`` under ``parent`` (ORB-SLAM2's ``ChangeParent``). Refused when
        ``parent`` is ``kf_id`` itself or in its subtree: the tree would get a cycle."""
        if parent not in self._parent:
            raise InputError(f"keyframe {parent} is not in the tree", field="parent")
        node = parent
        while node != -1:
            if node == kf_id:
                raise InputError(
                    f"keyframe {parent} lies under {kf_id}: it cannot be its parent",
                    field="parent",
                )
            node = self._parent[node]
        old = self._parent[kf_id]
        if old != -1:
            self._children[old].discard(kf_id)
        self._parent[kf_id] = parent
        self._children[parent].add(kf_id)

    def remove(self, kf_id: int, weights: Callable[[int], Mapping[int, int]]) -> None:
        """Take ``kf_id`` out of the tree, its children re-attached (see the module docstring).
        ``weights(k)``: ``{keyframe: shared points}`` of keyframe ``k``. The root, which
        has no parent to hand its children to, is refused."""
        parent = self._parent[kf_id]
        orphans = set(self._children[kf_id])
        if parent == -1 and orphans:
            raise InputError(
                f"keyframe {kf_id} has no parent to take its children (the root)", field="kf_id"
            )
        attached = {parent}
        while orphans:
            best: tuple[int, int, int] | None = None  # (shared, child, new parent)
            for child in sorted(orphans):
                counts = weights(child)
                for candidate in sorted(attached):
                    shared = counts.get(candidate, 0)
                    if shared > 0 and (best is None or shared > best[0]):
                        best = (shared, child, candidate)
            if best is None:
                break
            _, child, candidate = best
            self._move(child, candidate)
            attached.add(child)
            orphans.discard(child)
        for child in sorted(orphans):
            self._move(child, parent)
        if parent != -1:
            self._children[parent].discard(kf_id)
        del self._parent[kf_id], self._children[kf_id]

    def _move(self, child: int, parent: int) -> None:
        """Re-attach a child of a keyframe being removed (no cycle possible: ``parent`` lies
        outside the removed keyframe's subtree or in a sibling's)."""
        self._children[self._parent[child]].discard(child)
        self._parent[child] = parent
        self._children[parent].add(child)

    def edges(self) -> list[tuple[int, int]]:
        """``(child, parent)`` of every keyframe with a parent, by child id."""
        return sorted((k, p) for k, p in self._parent.items() if p != -1)
