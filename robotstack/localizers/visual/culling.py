"""Map point culling and redundant keyframe culling (ORB-SLAM2's local mapping rules).

- A recently created map point is bad when it was found in fewer than ``min_found_ratio`` of the
  frames in which it should have been visible, or when, ``grace_keyframes`` keyframes after its
  creation, fewer than ``min_keyframes`` keyframes observe it.
- A keyframe is redundant when at least ``redundancy_ratio`` (90 %) of its close stereo map points
  are seen, at the same or a finer scale (octave at most one coarser), by at least
  ``min_other_observers`` (3) other keyframes. Candidates are decided in order; a keyframe
  found redundant no longer counts as an observer for the ones after it, so a group of mutually
  redundant keyframes is thinned, not erased.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import NDArray


def recent_points_to_cull(
    *,
    found: NDArray[np.int64],
    visible: NDArray[np.int64],
    n_keyframes: NDArray[np.int64],
    keyframes_since_creation: NDArray[np.int64],
    min_found_ratio: float = 0.25,
    min_keyframes: int = 2,
    grace_keyframes: int = 2,
) -> NDArray[np.bool_]:
    """Mask of the points (all arrays (P,)) to mark bad.

    ``found``/``visible``: frames in which the point was matched as an inlier / predicted in view;
    ``n_keyframes``: keyframes observing it now; ``keyframes_since_creation``: keyframes inserted
    since the one that created it."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(visible > 0, found / np.maximum(visible, 1), 1.0)
    low_ratio = ratio < min_found_ratio
    few_views = (keyframes_since_creation >= grace_keyframes) & (n_keyframes < min_keyframes)
    return np.asarray(low_ratio | few_views | (n_keyframes == 0), dtype=np.bool_)


def redundant_keyframes(
    candidates: Sequence[int],
    keyframe_points: Mapping[int, Sequence[tuple[int, int]]],
    point_observers: Mapping[int, Mapping[int, int]],
    *,
    redundancy_ratio: float = 0.9,
    min_other_observers: int = 3,
) -> list[int]:
    """Keyframes among ``candidates`` (in the order given) that are redundant.

    ``keyframe_points[k]``: the ``(point, octave)`` pairs of keyframe ``k``'s close stereo map
    points; ``point_observers[p]``: ``{keyframe: octave}`` of every keyframe observing point ``p``.
    """
    removed: set[int] = set()
    for kf in candidates:
        points = keyframe_points.get(kf, ())
        if not points:
            continue
        n_redundant = 0
        for point, octave in points:
            others = 0
            for other, other_octave in point_observers.get(point, {}).items():
                if other == kf or other in removed:
                    continue
                if other_octave <= octave + 1:
                    others += 1
                    if others >= min_other_observers:
                        n_redundant += 1
                        break
        if n_redundant > redundancy_ratio * len(points):
            removed.add(kf)
    return [kf for kf in candidates if kf in removed]
