"""Map selection from multiple maps by the relative pose difference of map and interoceptive
sensor (paper 000, Section II): eqs. (1)-(6) and Algorithms 1 and 2.

The selector is a pure state machine over synchronous steps: :meth:`MapSelector.step` takes the
step stamp, one :class:`PoseEstimate` per map (frame: that map, which all share one aligned map
frame) and the interoceptive estimate (frame ``odom``), and returns a :class:`SelectionResult`.
It never reads a clock. See ``docs/selection.md`` for the decisions on the cases the paper leaves
open.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from robotstack.errors import InputError
from robotstack.estimate import PoseEstimate, Status
from robotstack.geometry import Pose2D, wrap_angles
from robotstack.selection.params import SelectorParams
from robotstack.selection.trace import InputState, MapTrace, SelectionStatus, StepTrace

_STATE_OF_STATUS = {Status.LOST: InputState.LOST, Status.INITIALIZING: InputState.INITIALIZING}


@dataclass(frozen=True, slots=True)
class SelectionResult:
    """Outcome of one step. ``estimate`` is the selected map's estimate (its pose is the final
    localization, frame: the map) when ``status`` is SELECTED, else ``None``: the robot stops."""

    stamp_ns: int
    status: SelectionStatus
    selected: str | None
    estimate: PoseEstimate | None
    trace: StepTrace

    @property
    def ok(self) -> bool:
        """True when a map was selected and its pose may be used."""
        return self.status is SelectionStatus.SELECTED

    @property
    def pose(self) -> Pose2D | None:
        """The selected pose (map→base_link, m and rad), or ``None``."""
        return self.estimate.pose if self.estimate is not None else None


class _Window:
    """Ring buffers of per-step differences for ``n`` sources: planar displacement length (m)
    and absolute wrapped yaw change (rad). Slot = step index mod w, so a source whose fill
    reaches w holds exactly the last w steps."""

    def __init__(self, n: int, window: int) -> None:
        self.window = window
        self.dist = np.zeros((n, window))
        self.turn = np.zeros((n, window))
        self.fill = np.zeros(n, dtype=np.int64)
        self.prev = np.zeros((n, 3))
        self.has_prev = np.zeros(n, dtype=bool)

    def push(self, slot: int, present: NDArray[np.bool_], poses: NDArray[np.float64]) -> None:
        """Record this step's poses ``(n, 3)`` of ``x, y, yaw`` where ``present``; a source
        that is missing, or present without a pose at the previous step, restarts its window."""
        moved = present & self.has_prev
        delta = poses - self.prev
        self.dist[moved, slot] = np.hypot(delta[moved, 0], delta[moved, 1])
        self.turn[moved, slot] = np.abs(wrap_angles(delta[moved, 2]))
        self.fill = np.where(moved, np.minimum(self.fill + 1, self.window), 0)
        self.prev[present] = poses[present]
        self.has_prev = present.copy()

    def means(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Eq. (1) per source: (mean displacement length m, mean |yaw change| rad); only
        meaningful where ``fill == window``."""
        return self.dist.mean(axis=1), self.turn.mean(axis=1)


class MapSelector:
    """The selector over a fixed list of maps (their order is the configuration order, which
    breaks ties). Construct once, call :meth:`step` at every localization step."""

    def __init__(self, map_names: Sequence[str], params: SelectorParams | None = None) -> None:
        names = tuple(map_names)
        if not names:
            raise InputError("the selector needs at least one map", field="map_names")
        for name in names:
            if not isinstance(name, str) or not name:
                raise InputError(f"map name must be a non-empty string, got {name!r}")
        if len(set(names)) != len(names):
            duplicate = next(n for n in names if names.count(n) > 1)
            raise InputError(f"map {duplicate!r} is listed twice", field="map_names")
        self.map_names = names
        self.params = params if params is not None else SelectorParams()
        self.reset()

    def reset(self) -> None:
        """Back to the start state: every map valid, every window empty, step 0."""
        n, w = len(self.map_names), self.params.window
        self._maps = _Window(n, w)
        self._odom = _Window(1, w)
        self._valid = np.ones(n, dtype=bool)
        self._last_seen: list[int | None] = [None] * n
        self._odom_last_seen: int | None = None
        self._last_stamp_ns: int | None = None
        self._selected: str | None = None
        self._step = 0

    @property
    def valid(self) -> tuple[str, ...]:
        """The current valid set M_pos, in configuration order."""
        return tuple(n for n, ok in zip(self.map_names, self._valid, strict=True) if ok)

    def step(
        self,
        stamp_ns: int,
        map_estimates: Mapping[str, PoseEstimate],
        odom_estimate: PoseEstimate | None,
    ) -> SelectionResult:
        """One synchronous step at ``stamp_ns`` (ns, strictly increasing).

        A map whose estimate is absent, LOST, INITIALIZING or older than ``max_age_s`` is
        missing: it leaves (or stays out of) the valid set, takes part in no comparison, and
        its window restarts. Raises :class:`InputError` for unknown map names, an estimate
        whose source differs from its key, stamps after the step, or stamps that run back.
        """
        self._check_stamp(stamp_ns, map_estimates)
        # Classify every input before any state changes, so a rejected step changes nothing.
        estimates = [map_estimates.get(name) for name in self.map_names]
        classified = [
            self._classify(estimate, stamp_ns, self._last_seen[i], name, name)
            for i, (name, estimate) in enumerate(zip(self.map_names, estimates, strict=True))
        ]
        odom_state, _ = self._classify(
            odom_estimate, stamp_ns, self._odom_last_seen, "odometry", None
        )

        n = len(self.map_names)
        slot = self._step % self.params.window
        states = [state for state, _ in classified]
        events: list[list[str]] = [[] for _ in range(n)]
        poses = np.zeros((n, 3))
        for i, (estimate, (state, detail)) in enumerate(zip(estimates, classified, strict=True)):
            if estimate is not None:
                self._last_seen[i] = estimate.stamp_ns
            if state is InputState.OK:
                assert estimate is not None and estimate.pose is not None
                poses[i] = (estimate.pose.x, estimate.pose.y, estimate.pose.yaw)
            elif self._valid[i]:
                self._valid[i] = False
                events[i].append(detail)
        present = np.array([s is InputState.OK for s in states], dtype=bool)
        self._maps.push(slot, present, poses)

        if odom_estimate is not None:
            self._odom_last_seen = odom_estimate.stamp_ns
        odom_pose = np.zeros((1, 3))
        if odom_state is InputState.OK:
            assert odom_estimate is not None and odom_estimate.pose is not None
            p = odom_estimate.pose
            odom_pose[0] = (p.x, p.y, p.yaw)
        self._odom.push(slot, np.array([odom_state is InputState.OK]), odom_pose)

        v = vd = vt = None
        if odom_state is not InputState.OK:
            status = SelectionStatus.NO_ODOMETRY
        elif not self._valid.any():
            status = SelectionStatus.NO_VALID_MAP
        elif self._odom.fill[0] < self.params.window:
            status = SelectionStatus.WARMING_UP
        else:
            v, vd, vt = self._indicators()
            self._update_sets(v, poses, present, events)
            status = SelectionStatus.SELECTED if self._valid.any() else SelectionStatus.NO_VALID_MAP

        selected: str | None = None
        estimate_out: PoseEstimate | None = None
        if status is SelectionStatus.SELECTED:
            assert v is not None
            selected = self._select(v)
            self._selected = selected
            estimate_out = map_estimates[selected]
        trace = self._trace(
            stamp_ns=stamp_ns,
            status=status,
            selected=selected,
            odom_state=odom_state,
            states=states,
            events=events,
            v=v,
            vd=vd,
            vt=vt,
        )
        self._last_stamp_ns = stamp_ns
        self._step += 1
        return SelectionResult(stamp_ns, status, selected, estimate_out, trace)

    def _check_stamp(self, stamp_ns: int, map_estimates: Mapping[str, PoseEstimate]) -> None:
        if self._last_stamp_ns is not None and stamp_ns <= self._last_stamp_ns:
            raise InputError(
                f"step stamp {stamp_ns} ns does not increase (previous {self._last_stamp_ns} ns)",
                source="selector",
                field="stamp_ns",
            )
        unknown = sorted(set(map_estimates) - set(self.map_names))
        if unknown:
            raise InputError(
                f"unknown map (known: {', '.join(self.map_names)})",
                source="map_estimates",
                field=unknown[0],
            )

    def _classify(
        self,
        estimate: PoseEstimate | None,
        stamp_ns: int,
        last_seen: int | None,
        name: str,
        expected_source: str | None,
    ) -> tuple[InputState, str]:
        """The input state of one estimate at this step and the text of a set change."""
        if estimate is None:
            return InputState.ABSENT, "absent: no estimate at this step"
        if expected_source is not None and estimate.source != expected_source:
            raise InputError(
                f"estimate from source {estimate.source!r} given as map {name!r}",
                source="map_estimates",
                field=name,
            )
        if estimate.stamp_ns > stamp_ns:
            raise InputError(
                f"estimate stamp {estimate.stamp_ns} ns lies after the step ({stamp_ns} ns)",
                source=name,
                field="stamp_ns",
            )
        if last_seen is not None and estimate.stamp_ns < last_seen:
            raise InputError(
                f"estimate stamp {estimate.stamp_ns} ns runs back (previous {last_seen} ns)",
                source=name,
                field="stamp_ns",
            )
        if estimate.status in _STATE_OF_STATUS:
            state = _STATE_OF_STATUS[estimate.status]
            return state, state.value + (f": {estimate.error}" if estimate.error else "")
        age_ns = stamp_ns - estimate.stamp_ns
        if age_ns > self.params.max_age_ns:
            return InputState.STALE, (
                f"stale: pose {age_ns / 1e9:.3f} s old (max {self.params.max_age_s:g} s)"
            )
        return InputState.OK, "ok"

    def _indicators(
        self,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Eqs. (1)-(4) for every map: (v, v_d m, v_theta rad); NaN where a window is short."""
        map_dist, map_turn = self._maps.means()
        odom_dist, odom_turn = self._odom.means()
        vd = np.abs(map_dist - odom_dist[0])
        vt = np.abs(map_turn - odom_turn[0])
        v = self.params.alpha * vd + (1.0 - self.params.alpha) * vt
        short = self._maps.fill < self.params.window
        return (
            np.where(short, np.nan, v),
            np.where(short, np.nan, vd),
            np.where(short, np.nan, vt),
        )

    def _update_sets(
        self,
        v: NDArray[np.float64],
        poses: NDArray[np.float64],
        present: NDArray[np.bool_],
        events: list[list[str]],
    ) -> None:
        """Algorithm 1, then Algorithm 2, on the current poses (eq. 5 distances)."""
        e_th = self.params.e_th_m
        # Every valid map has a full window here: it has been present since the start (or since
        # it was readmitted with a full window), so its fill is at least the odometry's, which is w.
        pos = np.flatnonzero(self._valid)
        e = _distances(poses[pos], poses[pos])
        beats = (e >= e_th) & (v[pos][:, None] > v[pos][None, :])
        for row in np.flatnonzero(beats.any(axis=1)):
            col = int(np.argmax(beats[row]))
            i, j = int(pos[row]), int(pos[col])
            self._valid[i] = False
            events[i].append(
                f"alg1: e={e[row, col]:.3f} m >= e_th to {self.map_names[j]} "
                f"and v={v[i]:.4g} > {v[j]:.4g}"
            )
        pos = np.flatnonzero(self._valid)
        neg = np.flatnonzero(~self._valid & present & ~np.isnan(v))
        if len(pos) == 0 or len(neg) == 0:
            return  # an empty M_pos readmits nobody: "every valid map" is not read vacuously
        e = _distances(poses[neg], poses[pos])
        for row in np.flatnonzero((e < e_th).all(axis=1)):
            i = int(neg[row])
            self._valid[i] = True
            events[i].append(f"alg2: within e_th of every valid map (max e={e[row].max():.3f} m)")

    def _select(self, v: NDArray[np.float64]) -> str:
        """Eq. (6): argmin v over M_pos; a tie keeps the current map, else configuration order."""
        pos = np.flatnonzero(self._valid)
        best = v[pos].min()
        tied = [self.map_names[i] for i in pos if v[i] == best]
        return self._selected if self._selected in tied else tied[0]

    def _trace(
        self,
        *,
        stamp_ns: int,
        status: SelectionStatus,
        selected: str | None,
        odom_state: InputState,
        states: list[InputState],
        events: list[list[str]],
        v: NDArray[np.float64] | None,
        vd: NDArray[np.float64] | None,
        vt: NDArray[np.float64] | None,
    ) -> StepTrace:
        v_list, vd_list, vt_list = (_as_optional_floats(a, len(states)) for a in (v, vd, vt))
        fills = self._maps.fill.tolist()
        valid = self._valid.tolist()
        maps = {
            name: MapTrace(
                input=states[i],
                window_fill=fills[i],
                v=v_list[i],
                v_d=vd_list[i],
                v_theta=vt_list[i],
                valid=valid[i],
                event="; ".join(events[i]) or None,
            )
            for i, name in enumerate(self.map_names)
        }
        return StepTrace(self._step, stamp_ns, status, selected, odom_state, maps)


def _distances(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Eq. (5): planar distances (m) between every pose of ``a`` and of ``b`` (rows x, y, yaw)."""
    return np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])


def _as_optional_floats(values: NDArray[np.float64] | None, n: int) -> list[float | None]:
    """Python floats, ``None`` for NaN (or everywhere when ``values`` is ``None``)."""
    if values is None:
        return [None] * n
    return [None if math.isnan(x) else x for x in values.tolist()]
