"""Injected gaps (``robotstack demo --inject-gaps``): LOST stretches and late frames in the map
localizers' output, between the localizers and the selector.

:class:`GapInjector` wraps the runtime's
:class:`~robotstack.runtime.localization_loop.FrameLocalizer` (the map localizers as the
runtime's assembly built them, in or out of process): every map runs on every frame as before,
and what the selector receives is changed, seeded and deterministic:

- **LOST stretches of one map** (its own, independent of the others): a map returns LOST for
  :data:`STRETCH_S` (0.5-2 s), every :data:`MAP_GAP_EVERY_S` on average (exponential);
- **LOST stretches of every map at once** (a covered camera, a crowd in front of it), 0.5-2 s,
  the first :data:`FIRST_COMMON_AFTER_S` after the selector's warm-up, then every
  :data:`COMMON_GAP_EVERY_S` (uniform): the selector's valid set runs empty there;
- **late frames**: with probability :data:`LATE_WITHIN_P` a map hands over the estimate of an
  earlier frame still within the selector's ``max_age_s`` (the selector brings it to the step's
  stamp with odometry), with :data:`LATE_BEYOND_P` one older than ``max_age_s`` (stale, so
  missing at that step). The estimate keeps its own stamp and pose, as a slow localizer's would.

Times are from the first frame the injector sees. The counts of what was injected are in
:attr:`GapInjector.counts` (report.json ``conditions.<c>.injected``).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence

import numpy as np

from robotstack.clock import NS_PER_S
from robotstack.estimate import PoseEstimate, Status
from robotstack.runtime.localization_loop import FrameLocalizer
from robotstack.stereo import StereoFrame

#: Duration range (s) of one LOST stretch.
STRETCH_S = (0.5, 2.0)
#: Mean time (s) between the starts of one map's own LOST stretches.
MAP_GAP_EVERY_S = 10.0
#: The first stretch of every map at once starts this long (s) after the warm-up ...
FIRST_COMMON_AFTER_S = 2.0
#: ... and the next ones this long (s, uniform range) after the previous one's start.
COMMON_GAP_EVERY_S = (15.0, 25.0)
#: Per map and frame: probability of a late estimate within ``max_age_s`` ...
LATE_WITHIN_P = 0.08
#: ... and of one older than ``max_age_s``.
LATE_BEYOND_P = 0.04

#: Error text of an injected LOST estimate (the selector's trace shows it).
LOST_ERROR = "injected LOST stretch"
#: What :attr:`GapInjector.counts` counts per map.
COUNT_KEYS = ("lost_steps", "late_within_steps", "late_beyond_steps")

Intervals = list[tuple[float, float]]


def _stretches(
    rng: np.random.Generator, first_s: float, every: float, horizon_s: float
) -> Intervals:
    """LOST stretches (start, end) in s, exponential spacing of mean ``every``."""
    out: Intervals = []
    start = first_s + float(rng.exponential(every))
    while start < horizon_s:
        end = start + float(rng.uniform(*STRETCH_S))
        out.append((start, end))
        start = end + float(rng.exponential(every))
    return out


def common_stretches(seed: int, warmup_s: float, horizon_s: float) -> Intervals:
    """The stretches (s from the first frame) in which every map is LOST."""
    rng = np.random.default_rng([seed, 0])
    out: Intervals = []
    start = warmup_s + FIRST_COMMON_AFTER_S
    while start < horizon_s:
        out.append((start, start + float(rng.uniform(*STRETCH_S))))
        start += float(rng.uniform(*COMMON_GAP_EVERY_S))
    return out


def _inside(intervals: Intervals, t_s: float) -> bool:
    return any(a <= t_s < b for a, b in intervals)


class GapInjector:
    """A :class:`FrameLocalizer` that hands over ``inner``'s estimates with injected LOST
    stretches and late frames (module docstring). ``frame_period_s``: time between frames;
    ``max_age_s``: the selector's; ``warmup_s``: the selector's warm-up (no common stretch
    before it); ``horizon_s``: how far ahead stretches are drawn."""

    def __init__(
        self,
        inner: FrameLocalizer,
        map_names: Sequence[str],
        *,
        seed: int,
        frame_period_s: float,
        max_age_s: float,
        warmup_s: float,
        horizon_s: float,
    ) -> None:
        if not (frame_period_s > 0 and max_age_s > 0):
            raise ValueError("frame_period_s and max_age_s must be positive")
        self.inner = inner
        self.map_names = tuple(map_names)
        self.seed = seed
        #: Frames late: the most that stays within ``max_age_s`` (0: no such lag), the fewest
        #: that is beyond it.
        self.within_lag = math.floor(max_age_s / frame_period_s * (1 - 1e-9))
        self.beyond_lag = math.floor(max_age_s / frame_period_s) + 1
        self.common = common_stretches(seed, warmup_s, horizon_s)
        self.own = {
            name: _stretches(np.random.default_rng([seed, 1 + i]), 0.0, MAP_GAP_EVERY_S, horizon_s)
            for i, name in enumerate(self.map_names)
        }
        self._history = {name: deque[PoseEstimate](maxlen=self.beyond_lag) for name in map_names}
        self._origin_ns: int | None = None
        self._frame = 0
        self.counts: dict[str, dict[str, int]] = {
            name: dict.fromkeys(COUNT_KEYS, 0) for name in self.map_names
        }
        self.common_steps = 0

    def localize(self, stamp_ns: int, frame: StereoFrame) -> Mapping[str, PoseEstimate]:
        estimates = dict(self.inner.localize(stamp_ns, frame))
        if self._origin_ns is None:
            self._origin_ns = stamp_ns
        t_s = (stamp_ns - self._origin_ns) / NS_PER_S
        common = _inside(self.common, t_s)
        self.common_steps += common
        for i, name in enumerate(self.map_names):
            real = estimates.get(name)
            if real is None:
                continue
            history = self._history[name]
            counts = self.counts[name]
            draw = float(np.random.default_rng([self.seed, 1000 + i, self._frame]).random())
            if common or _inside(self.own[name], t_s):
                estimates[name] = PoseEstimate(
                    stamp_ns, name, real.frame, Status.LOST, error=LOST_ERROR
                )
                counts["lost_steps"] += 1
            elif draw < LATE_BEYOND_P and len(history) >= self.beyond_lag:
                estimates[name] = history[-self.beyond_lag]
                counts["late_beyond_steps"] += 1
            elif draw < LATE_BEYOND_P + LATE_WITHIN_P and 0 < self.within_lag <= len(history):
                estimates[name] = history[-self.within_lag]
                counts["late_within_steps"] += 1
            history.append(real)
        self._frame += 1
        return estimates

    def close(self) -> None:
        self.inner.close()
