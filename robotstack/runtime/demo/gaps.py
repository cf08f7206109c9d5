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
- **late frames**: a map starts a late stretch with probability :data:`LATE_WITHIN_P` per
  frame (lag: the most frames that stay within the selector's ``max_age_s``; 1-3 frames long)
  or :data:`LATE_BEYOND_P` (lag: the fewest frames beyond ``max_age_s``; 2-4 frames long).
  During it the map hands over its estimate of the frame ``lag`` frames back, as a pipelined
  localizer that fell behind: never older than what it handed over last (stamps do not run
  back), so the stretch starts by repeating the last estimate. The estimate keeps its own stamp
  and pose; the selector brings one within ``max_age_s`` to the step's stamp with odometry and
  counts an older one as missing (stale).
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
#: Mean time (s) between the starts of one map's own LOST stretches: 3 a minute, as the
#: realistic streams of :mod:`robotstack.selection.streams`.
MAP_GAP_EVERY_S = 20.0
#: The first stretch of every map at once starts this long (s) after the warm-up ...
FIRST_COMMON_AFTER_S = 2.0
#: ... and the next ones this long (s, uniform range) after the previous one's start.
COMMON_GAP_EVERY_S = (30.0, 45.0)
#: Per map and frame: probability that a late stretch within ``max_age_s`` starts ...
LATE_WITHIN_P = 0.03
#: ... and one beyond ``max_age_s``.
LATE_BEYOND_P = 0.015
#: Length range (frames, inclusive) of a late stretch within / beyond ``max_age_s``.
LATE_WITHIN_FRAMES = (1, 3)
LATE_BEYOND_FRAMES = (2, 4)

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
        self.max_age_ns = round(max_age_s * NS_PER_S)
        #: Each map's real estimates of the last frames (the newest last).
        self._history = {
            name: deque[PoseEstimate](maxlen=self.beyond_lag + 1) for name in map_names
        }
        #: What each map handed over last, and its late stretch: (lag, frames left).
        self._handed: dict[str, PoseEstimate] = {}
        self._late = dict.fromkeys(self.map_names, (0, 0))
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
            self._history[name].append(real)
            rng = np.random.default_rng([self.seed, 1000 + i, self._frame])
            if common or _inside(self.own[name], t_s):
                out = PoseEstimate(stamp_ns, name, real.frame, Status.LOST, error=LOST_ERROR)
                self.counts[name]["lost_steps"] += 1
                self._late[name] = (0, 0)
            else:
                out = self._late_estimate(name, real, rng)
            self._handed[name] = out
            estimates[name] = out
        self._frame += 1
        return estimates

    def _late_estimate(
        self, name: str, real: PoseEstimate, rng: np.random.Generator
    ) -> PoseEstimate:
        """``real``, or in a late stretch (started here with the module's probabilities) the
        estimate ``lag`` frames back, never older than the last one handed over."""
        lag, left = self._late[name]
        if left == 0:
            draw = float(rng.random())
            if draw < LATE_BEYOND_P:
                lag, left = self.beyond_lag, int(rng.integers(*LATE_BEYOND_FRAMES, endpoint=True))
            elif draw < LATE_BEYOND_P + LATE_WITHIN_P and self.within_lag > 0:
                lag, left = self.within_lag, int(rng.integers(*LATE_WITHIN_FRAMES, endpoint=True))
            else:
                return real
        self._late[name] = (lag, left - 1)
        history, last = self._history[name], self._handed.get(name)
        if last is None or len(history) <= lag:
            return real
        candidate = history[-1 - lag]
        out = candidate if candidate.stamp_ns >= last.stamp_ns else last
        if out.ok:
            beyond = real.stamp_ns - out.stamp_ns > self.max_age_ns
            self.counts[name]["late_beyond_steps" if beyond else "late_within_steps"] += 1
        elif out.error == LOST_ERROR:  # the injected LOST estimate handed over once more
            self.counts[name]["lost_steps"] += 1
        return out

    def close(self) -> None:
        self.inner.close()
