"""Map selection from multiple maps by the relative pose difference of map and interoceptive
sensor (paper 000, Section II): eqs. (1)-(6) and Algorithms 1 and 2.

The selector is a pure state machine over synchronous steps: :meth:`MapSelector.step` takes the
step stamp, one :class:`PoseEstimate` per map (frame: that map, which all share one aligned map
frame) and the interoceptive estimate (frame ``odom``), and returns a :class:`SelectionResult`.
It never reads a clock. See ``docs/selection.md`` for the decisions on the cases the paper leaves
open.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from robotstack.errors import InputError
from robotstack.estimate import PoseEstimate, Status
from robotstack.geometry import Pose2D, is_finite_pose, wrap_angles
from robotstack.selection.params import EmptySetPolicy, SelectorParams
from robotstack.selection.trace import InputState, MapTrace, SelectionStatus, StepTrace

_STATE_OF_STATUS = {Status.LOST: InputState.LOST, Status.INITIALIZING: InputState.INITIALIZING}


@dataclass(frozen=True, slots=True)
class SelectionResult:
    """Outcome of one step. When ``status`` is SELECTED, ``estimate`` is the selected map's
    estimate as it came in (its own stamp and pose, frame: the map) and ``pose`` that pose
    brought to the odometry's stamp at this step (map→base_link, m and rad), which is what the
    maps were compared at; otherwise both are ``None``: the robot stops."""

    stamp_ns: int
    status: SelectionStatus
    selected: str | None
    estimate: PoseEstimate | None
    trace: StepTrace
    pose: Pose2D | None = None

    @property
    def ok(self) -> bool:
        """True when a map was selected and its pose may be used."""
        return self.status is SelectionStatus.SELECTED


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

    def push(
        self,
        slot: int,
        present: NDArray[np.bool_],
        poses: NDArray[np.float64],
        keep: NDArray[np.bool_] | None = None,
    ) -> None:
        """Record this step's poses ``(n, 3)`` of ``x, y, yaw`` where ``present``. A source
        without a pose that is to ``keep`` its window (late, or in a gap it may bridge) has no
        motion in this step's slot and its next present pose is differenced with its last one,
        so the window's sum still spans every step. Any other source without a pose, or one
        present without a pose before, restarts its window."""
        waiting = np.zeros_like(present) if keep is None else keep & self.has_prev & ~present
        moved = present & self.has_prev
        delta = poses - self.prev
        self.dist[moved, slot] = np.hypot(delta[moved, 0], delta[moved, 1])
        self.turn[moved, slot] = np.abs(wrap_angles(delta[moved, 2]))
        self.dist[waiting, slot] = 0.0
        self.turn[waiting, slot] = 0.0
        self.fill = np.where(moved | waiting, np.minimum(self.fill + 1, self.window), 0)
        self.prev[present] = poses[present]
        self.has_prev = present | waiting

    def spread(self, source: int, slot: int, steps: int, reference: _Window) -> None:
        """Spread ``source``'s difference in ``slot``, which spans the last ``steps`` steps (a
        gap whose window was kept, and this step), over those steps' slots in proportion to
        ``reference``'s (the odometry's) differences in the same slots: evenly where the
        reference did not move. The window's sum is unchanged; the gap's slots then leave the
        window with their share of the motion instead of none, so the mean does not
        overstate the motion while they leave (see ``docs/selection.md``)."""
        slots = (slot - np.arange(min(steps, self.window))) % self.window
        for mine, theirs in ((self.dist, reference.dist), (self.turn, reference.turn)):
            weights = theirs[0, slots]
            total = float(weights.sum())
            share = weights / total if total > 0.0 else np.full(len(slots), 1.0 / len(slots))
            mine[source, slots] = mine[source, slot] * share

    def means(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Eq. (1) per source: (mean displacement length m, mean |yaw change| rad); only
        meaningful where ``fill == window``."""
        return self.dist.mean(axis=1), self.turn.mean(axis=1)

    @property
    def full(self) -> NDArray[np.bool_]:
        """Sources whose window holds w differences."""
        return self.fill >= self.window


class _OdometryHistory:
    """The interoceptive poses of the recent steps (stamp ns, pose in ``odom``), enough to
    bring a map pose up to ``max_age`` old to the odometry's stamp."""

    def __init__(self, max_age_ns: int) -> None:
        self.max_age_ns = max_age_ns
        self.stamps: list[int] = []
        self.poses: list[Pose2D] = []

    def add(self, stamp_ns: int, pose: Pose2D) -> None:
        """Record the odometry of a step (stamps that do not increase are already known)."""
        if self.stamps and stamp_ns <= self.stamps[-1]:
            return
        self.stamps.append(stamp_ns)
        self.poses.append(pose)
        keep_from = max(bisect.bisect_left(self.stamps, stamp_ns - self.max_age_ns) - 1, 0)
        del self.stamps[:keep_from]
        del self.poses[:keep_from]

    def at(self, stamp_ns: int) -> Pose2D | None:
        """The odometry at ``stamp_ns``, interpolated between recorded steps; ``None`` outside."""
        index = bisect.bisect_left(self.stamps, stamp_ns)
        if index == len(self.stamps):
            return None
        if self.stamps[index] == stamp_ns:
            return self.poses[index]
        if index == 0:
            return None
        a, b = self.stamps[index - 1], self.stamps[index]
        return self.poses[index - 1].interpolate(self.poses[index], (stamp_ns - a) / (b - a))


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
        self._last_seen: list[int | None] = [None] * len(names)
        self._odom_last_seen: int | None = None
        self._last_stamp_ns: int | None = None
        self._step = 0
        self.reset()

    def reset(self) -> None:
        """Back to the start state: every map valid (not compared yet), every window empty,
        step 0."""
        self._restart()
        self._last_seen = [None] * len(self.map_names)
        self._odom_last_seen = None
        self._last_stamp_ns = None
        self._step = 0

    def _restart(self) -> None:
        """Every map valid and pending, every window and the odometry history empty."""
        n, w = len(self.map_names), self.params.window
        self._maps = _Window(n, w)
        self._odom = _Window(1, w)
        self._history = _OdometryHistory(self.params.max_age_ns)
        self._valid = np.ones(n, dtype=bool)
        self._pending = np.ones(n, dtype=bool)
        #: Maps known to disagree with a compared map (removed by Algorithm 1, or failing
        #: Algorithm 2 with a full window) since they last agreed.
        self._removed = np.zeros(n, dtype=bool)
        #: After a re-initialization until a new comparison starts: only maps near the last
        #: selection carried by odometry may start it (at the start, every map may).
        self._reinit = False
        #: Per map: consecutive steps within e_th of the last selection carried by odometry
        #: while a re-initialization waits (a map known to disagree needs a full window of them).
        self._near_steps = np.zeros(n, dtype=np.int64)
        self._selected: str | None = None
        #: The last selected pose (map frame, at the odometry's stamp), the odometry then and
        #: its epoch then (a restart of the odometry since makes it unusable).
        self._fix: tuple[Pose2D, Pose2D, int] | None = None
        #: The odometry's pose at the current step (``None`` when it is not fresh).
        self._odom_now: Pose2D | None = None
        #: Per map at the current step: LOST or INITIALIZING with nothing in its window (it has
        #: looked and placed nothing since its window restarted: it can neither confirm nor
        #: contradict a start, so the start quorum does not wait for it).
        self._silent = np.zeros(n, dtype=bool)
        #: Per map: steps since its last fresh pose, whether one of them was missing (not only
        #: late), and the odometry at its last fresh pose with the odometry's epoch then (the
        #: epoch counts the odometry's restarts), to carry that pose across a gap.
        self._gap = np.zeros(n, dtype=np.int64)
        self._missed = np.zeros(n, dtype=bool)
        self._anchor: list[tuple[Pose2D, int] | None] = [None] * n
        self._odom_epoch = 0
        #: Per map at the current step, when it was fresh at the step before too: its distance
        #: (m) from its previous pose carried by the odometry's motion since (NaN otherwise).
        self._jump = np.full(n, np.nan)

    @property
    def valid(self) -> tuple[str, ...]:
        """The current valid set M_pos, in configuration order (compared or pending)."""
        return tuple(n for n, ok in zip(self.map_names, self._valid, strict=True) if ok)

    def step(
        self,
        stamp_ns: int,
        map_estimates: Mapping[str, PoseEstimate],
        odom_estimate: PoseEstimate | None,
    ) -> SelectionResult:
        """One synchronous step at ``stamp_ns`` (ns, strictly increasing).

        A map whose estimate is late (older than ``max_age_s``, up to ``max_gap_s``) sits the
        step out and keeps its window and place until its next fresh pose, which is checked
        against its last one carried by odometry (a compared map that fails leaves); one
        absent, LOST, INITIALIZING or older is missing: it takes part in no comparison, a
        compared valid map leaves the valid set, a pending one stays, and its window restarts
        unless the gap may be bridged (``bridge_gaps``, checked the same way when it is back).
        Every present map pose is brought to the odometry's stamp with the odometry motion in
        between, so maps are compared at one time. A compared map fresh at consecutive steps
        whose pose jumps e_th or more from its previous one carried by odometry leaves the
        valid set after Algorithm 1 (see ``docs/selection.md``, "Jumps without a gap").
        Raises :class:`InputError` for unknown map names, an estimate whose source differs from
        its key, stamps after the step, or stamps that run back.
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
        compared_before = bool((self._valid & ~self._pending).any())

        odom_pose: Pose2D | None = None
        if odom_state is InputState.OK:
            assert odom_estimate is not None and odom_estimate.pose is not None
            odom_pose = odom_estimate.pose
            self._history.add(odom_estimate.stamp_ns, odom_pose)
        if odom_estimate is not None:
            self._odom_last_seen = odom_estimate.stamp_ns
        if odom_state not in (InputState.OK, InputState.LATE):
            self._odom_epoch += 1
        odom_row = np.zeros((1, 3)) if odom_pose is None else odom_pose.as_array()[None, :]
        self._odom.push(
            slot,
            np.array([odom_pose is not None]),
            odom_row,
            np.array([odom_state is InputState.LATE]),
        )

        states = [state for state, _ in classified]
        events: list[list[str]] = [[] for _ in range(n)]
        compared_poses: list[Pose2D | None] = [None] * n
        poses = np.zeros((n, 3))
        for i, (estimate, (state, detail)) in enumerate(zip(estimates, classified, strict=True)):
            if estimate is not None:
                self._last_seen[i] = estimate.stamp_ns
            if state is InputState.OK:
                assert estimate is not None and estimate.pose is not None
                pose = self._at_odometry_stamp(estimate, odom_estimate, odom_pose)
                compared_poses[i] = pose
                poses[i] = pose.as_array()
            elif state is not InputState.LATE and self._valid[i] and not self._pending[i]:
                self._valid[i] = False
                events[i].append(detail)
        present = np.array([s is InputState.OK for s in states], dtype=bool)
        late = np.array([s is InputState.LATE for s in states], dtype=bool)
        keep, spans = self._bridge(present, late, poses, odom_pose, events)
        self._maps.push(slot, present, poses, keep)
        for i in np.flatnonzero(spans > 1).tolist():
            self._maps.spread(i, slot, int(spans[i]), self._odom)
        no_pose = np.array([s in (InputState.LOST, InputState.INITIALIZING) for s in states])
        self._silent = no_pose & (self._maps.fill == 0)

        v, vd, vt = self._indicators(present, odom_pose is not None)
        self._odom_now = odom_pose
        if odom_state is not InputState.OK:
            status = SelectionStatus.NO_ODOMETRY
        elif not self._odom.full[0]:
            status = SelectionStatus.WARMING_UP
        else:
            self._update_sets(v, poses, present, events)
            status = SelectionStatus.WARMING_UP
        compared = self._valid & ~self._pending
        if compared.any():
            if status is SelectionStatus.WARMING_UP and self._odom.full[0]:
                fresh = (compared & present).any()
                status = SelectionStatus.SELECTED if fresh else SelectionStatus.NO_FRESH_MAP
        elif compared_before:
            self._on_empty(events)
            if status is not SelectionStatus.NO_ODOMETRY:
                status = SelectionStatus.NO_VALID_MAP
        if status is not SelectionStatus.NO_ODOMETRY and not self._valid.any():
            status = SelectionStatus.NO_VALID_MAP

        selected: str | None = None
        estimate_out: PoseEstimate | None = None
        pose_out: Pose2D | None = None
        if status is SelectionStatus.SELECTED:
            selected = self._select(v)
            index = self.map_names.index(selected)
            self._selected = selected
            estimate_out = map_estimates[selected]
            pose_out = compared_poses[index]
            assert odom_pose is not None and pose_out is not None
            self._fix = (pose_out, odom_pose, self._odom_epoch)
        trace = self._trace(
            stamp_ns=stamp_ns,
            status=status,
            selected=estimate_out,
            odom_state=odom_state,
            odom_estimate=odom_estimate,
            states=states,
            estimates=estimates,
            poses=compared_poses,
            events=events,
            indicators=(v, vd, vt),
        )
        self._last_stamp_ns = stamp_ns
        self._step += 1
        return SelectionResult(stamp_ns, status, selected, estimate_out, trace, pose_out)

    def _at_odometry_stamp(
        self, estimate: PoseEstimate, odom_estimate: PoseEstimate | None, odom_pose: Pose2D | None
    ) -> Pose2D:
        """The map pose moved by the odometry's motion from the estimate's stamp to the
        odometry's (as is where the odometry of the recent steps does not reach its stamp)."""
        assert estimate.pose is not None
        if odom_pose is None or odom_estimate is None:
            return estimate.pose
        if estimate.stamp_ns >= odom_estimate.stamp_ns:
            return estimate.pose
        then = self._history.at(estimate.stamp_ns)
        if then is None:
            return estimate.pose
        return estimate.pose @ odom_pose.relative_to(then)

    def _bridge(
        self,
        present: NDArray[np.bool_],
        late: NDArray[np.bool_],
        poses: NDArray[np.float64],
        odom_pose: Pose2D | None,
        events: list[list[str]],
    ) -> tuple[NDArray[np.bool_], NDArray[np.int64]]:
        """Which maps without a fresh pose keep their window at this step (late ones, and
        with ``bridge_gaps`` those missing for at most w/2 steps), and, for a map back from a
        gap whose window was kept (late steps only, or bridged), whether it goes on: only if
        its pose is within e_th of its last pose carried across the gap by the odometry's
        motion, else the window restarts (a relocalization elsewhere) and a compared valid map
        leaves M_pos (a late-only gap keeps a compared map's place, and its jump would
        otherwise be selected when no other compared map is there to disagree). Returns the
        maps that keep their window and, per map, the steps its difference at this step spans
        (the gap's and this one for a map that goes on after a gap, else 1)."""
        p = self.params
        moved = self._own_motion_error(present, poses, odom_pose)
        self._jump = np.where(present & (self._gap == 0), moved, np.nan)
        back = present & (self._gap > 0) & self._maps.has_prev
        spans = np.ones(len(self.map_names), dtype=np.int64)
        for i in np.flatnonzero(back).tolist():
            e = float(moved[i])
            if math.isnan(e):
                text = "back: no odometry across the gap, window restarts"
            elif e < p.e_th_m:
                events[i].append(
                    f"back: e={e:.3f} m < e_th to its last pose carried by odometry, window kept"
                )
                spans[i] = self._gap[i] + 1
                continue
            else:
                text = f"back: e={e:.3f} m >= e_th to its last pose carried by odometry, "
                text += "window restarts"
            self._maps.has_prev[i] = False
            if self._valid[i] and not self._pending[i]:
                self._valid[i] = False
                text += ", leaves the valid set"
            events[i].append(text)
        anchor_now = None if odom_pose is None else (odom_pose, self._odom_epoch)
        for i in np.flatnonzero(present).tolist():
            self._anchor[i] = anchor_now
        self._gap = np.where(present, 0, self._gap + 1)
        self._missed = ~present & (self._missed | ~late)
        keep = ~present & (late & ~self._missed)
        if p.bridge_gaps:
            keep |= ~present & (2 * self._gap <= p.window)
        return keep, spans

    def _own_motion_error(
        self, present: NDArray[np.bool_], poses: NDArray[np.float64], odom_pose: Pose2D | None
    ) -> NDArray[np.float64]:
        """Per present map with a previous pose: the planar distance (m) of its pose now from
        its previous pose carried to this step by the odometry's motion since (eq. 5 against
        its own dead-reckoned pose); NaN where that is not defined (no odometry now or at its
        previous pose, or the odometry went missing in between)."""
        out = np.full(len(self.map_names), np.nan)
        if odom_pose is None:
            return out
        for i in np.flatnonzero(present & self._maps.has_prev).tolist():
            anchor = self._anchor[i]
            if anchor is None or anchor[1] != self._odom_epoch:
                continue
            carried = Pose2D(*self._maps.prev[i].tolist()) @ odom_pose.relative_to(anchor[0])
            out[i] = math.hypot(poses[i, 0] - carried.x, poses[i, 1] - carried.y)
        return out

    def _on_empty(self, events: list[list[str]]) -> None:
        """The last compared valid map went missing: apply ``params.on_empty``."""
        policy = self.params.on_empty
        if policy is EmptySetPolicy.HOLD:
            for i in np.flatnonzero(self._valid).tolist():
                events[i].append("hold: every compared map went missing; valid again after reset")
            self._valid[:] = False
            self._pending[:] = False
            return
        if policy is EmptySetPolicy.RESTART:
            self._restart()
            for i in range(len(self.map_names)):
                events[i].append(
                    "restart: every compared map went missing; all maps valid, windows empty"
                )
            return
        # Only maps within e_th of the last selected pose, carried forward with the odometry's
        # motion (the robot is stopped meanwhile), may start the new comparison: a map that
        # came back from a gap was not checked against anything, and a wrong relocalization
        # would otherwise win the start (2.2 m off, demo with injected gaps); the maps compared
        # until the set emptied may have relocalized wrong themselves. The others join through
        # Algorithm 2 once a map is compared again; until then nothing is selected and the
        # robot stays stopped.
        self._reinit = True
        self._near_steps[:] = 0
        back = ~self._removed & ~self._valid
        for i in np.flatnonzero(back).tolist():
            events[i].append(
                "reinit: every compared map went missing; "
                "valid again, compared once its window is full"
            )
        self._valid |= back
        self._pending |= back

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
        if not is_finite_pose(estimate.pose):
            # a plugin can build a pose past Pose2D's checks; NaN must not enter eqs. (1)-(6)
            return InputState.LOST, f"lost: pose is not finite ({estimate.pose!r})"
        age_ns = stamp_ns - estimate.stamp_ns
        if age_ns > max(self.params.max_age_ns, self.params.max_gap_ns):
            return InputState.STALE, (
                f"stale: pose {age_ns / 1e9:.3f} s old (max {self.params.max_age_s:g} s, "
                f"late up to {self.params.gap_s:g} s)"
            )
        if age_ns > self.params.max_age_ns:
            return InputState.LATE, f"late: pose {age_ns / 1e9:.3f} s old, window kept"
        return InputState.OK, "ok"

    def _indicators(
        self, present: NDArray[np.bool_], odom_present: bool
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Eqs. (1)-(4) for every map: (v, v_d m, v_theta rad); NaN where a window is short
        or a source has no fresh pose at this step (a late window lacks this step's motion)."""
        map_dist, map_turn = self._maps.means()
        odom_dist, odom_turn = self._odom.means()
        vd = np.abs(map_dist - odom_dist[0])
        vt = np.abs(map_turn - odom_turn[0])
        v = self.params.alpha * vd + (1.0 - self.params.alpha) * vt
        short = ~self._maps.full | ~present | (not (self._odom.full[0] and odom_present))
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
        """Pending maps with a full window join the comparison (:meth:`_admit_pending`), then
        Algorithm 1, then Algorithm 2, on the current poses (eq. 5 distances)."""
        p = self.params
        compared_before = self._valid & ~self._pending
        newcomers = self._admit_pending(present, poses, events)
        # Every compared valid map has a full window here: it has been present (or late) since
        # it was compared first (or readmitted with a full window), else it would have left. A
        # late one has no pose at this step and sits the comparisons out.
        pos = np.flatnonzero(self._valid & ~self._pending & present)
        e = _distances(poses[pos], poses[pos])
        vp = v[pos]
        beats = (e >= p.e_th_m) & (
            vp[:, None] > np.maximum(p.removal_factor * vp[None, :], vp[None, :] + p.removal_margin)
        )
        for row in np.flatnonzero(beats.any(axis=1)):
            col = int(np.argmax(beats[row]))
            i, j = int(pos[row]), int(pos[col])
            self._valid[i] = False
            self._removed[i] = True
            events[i].append(
                f"alg1: e={e[row, col]:.3f} m >= e_th to {self.map_names[j]} "
                f"and v={v[i]:.4g} > {v[j]:.4g}"
            )
        self._leave_on_jump(present & compared_before, events)
        pos = np.flatnonzero(self._valid & ~self._pending & present)
        neg = np.flatnonzero(~self._valid & present & ~np.isnan(v))
        if len(pos) == 0 or len(neg) == 0:
            return  # no compared valid map readmits nobody: "every valid map" is not vacuous
        e = _distances(poses[neg], poses[pos])
        agree: NDArray[np.bool_] = np.all(e < p.e_th_m, axis=1)
        for k, m in enumerate(neg.tolist()):
            if agree[k]:
                self._valid[m] = True
                self._removed[m] = False
                events[m].append(f"alg2: within e_th of every valid map (max e={e[k].max():.3f} m)")
                continue
            # Known to disagree with a compared map: a re-initialization leaves it out.
            self._removed[m] = True
            if newcomers[m]:
                far = int(np.argmax(e[k]))
                events[m].append(
                    f"out: e={e[k, far]:.3f} m >= e_th to {self.map_names[int(pos[far])]}, "
                    "which was compared before"
                )

    def _leave_on_jump(self, candidates: NDArray[np.bool_], events: list[list[str]]) -> None:
        """After Algorithm 1: a ``candidate`` (present, compared before this step) still valid
        whose pose moved e_th or more away from its
        previous step's pose carried by the odometry (a relocalization jump without a gap)
        leaves M_pos, as one back from a gap that fails that check does. Algorithm 1 needs a
        pair, so without this a lone compared map's jump would be selected; and of a pair, the
        jumped map can win Algorithm 1 on v noise (a jump of d adds only about alpha * d / w
        to v). Its window is kept: it returns through Algorithm 2 (or, after a
        re-initialization, starts near the carried selection), so it is selected again only
        where another reference agrees with its new pose. A map that starts at this step was
        confirmed by that start (agreeing maps, or the carried selection) and is not checked."""
        jumped = candidates & self._valid & (self._jump >= self.params.e_th_m)
        for i in np.flatnonzero(jumped).tolist():
            self._valid[i] = False
            events[i].append(
                f"jump: e={self._jump[i]:.3f} m >= e_th to its last pose carried by odometry, "
                "leaves the valid set"
            )

    def _carried(self) -> bool:
        """Whether the last selection can be carried to this step by the odometry: there is
        one, the odometry is fresh now and has not gone missing since."""
        return (
            self._fix is not None
            and self._odom_now is not None
            and self._fix[2] == self._odom_epoch
        )

    def _near_fix(
        self, poses: NDArray[np.float64], present: NDArray[np.bool_]
    ) -> NDArray[np.float64]:
        """Eq. (5) distance (m) of each present map to the last selected pose carried to this
        step with the odometry's motion since (dead reckoning); inf where not defined (no
        selection yet, no odometry now, or the odometry went missing since)."""
        far = np.full(len(self.map_names), np.inf)
        if not self._carried():
            return far
        assert self._fix is not None and self._odom_now is not None
        pose, odom_then, _ = self._fix
        carried = pose @ self._odom_now.relative_to(odom_then)
        distance = np.hypot(poses[:, 0] - carried.x, poses[:, 1] - carried.y)
        return np.where(present, distance, far)

    def _admit_pending(
        self, present: NDArray[np.bool_], poses: NDArray[np.float64], events: list[list[str]]
    ) -> NDArray[np.bool_]:
        """Pending maps whose window is full are compared from this step.

        While no map is compared (the start, a re-initialization) they start the comparison
        if confirmed (:meth:`_start`). Later, a pending map joins like a returning one,
        through Algorithm 2: it must agree with the maps already compared. Returns the maps
        that join through Algorithm 2 (not yet valid).
        """
        ready = self._pending & present & self._maps.full
        newcomers = np.zeros_like(ready)
        if not (self._valid & ~self._pending).any():
            return self._start(ready, present, poses, events)
        if not ready.any():
            return newcomers
        for i in np.flatnonzero(ready).tolist():
            events[i].append("compared: window full, joins through Algorithm 2")
        self._pending &= ~ready
        self._valid &= ~ready
        return ready

    def _start(
        self,
        ready: NDArray[np.bool_],
        present: NDArray[np.bool_],
        poses: NDArray[np.float64],
        events: list[list[str]],
    ) -> NDArray[np.bool_]:
        """No map is compared: start the comparison from the ready maps (pending, fresh, full
        window) when they are confirmed. After a re-initialization the confirmation is the
        last selection carried by odometry: each starter within e_th of it, and a map known to
        disagree (M_neg, not pending) within e_th of it at each of the last w steps, as
        Algorithm 2 against the carried selection held for a full window; otherwise it is
        agreement among the maps, :meth:`_start_group`. The start waits while a present
        pending map that could start has its window at least three quarters full. Returns the
        ready maps that join through Algorithm 2 instead (not yet valid)."""
        p = self.params
        newcomers = np.zeros_like(ready)
        carried = self._reinit and self._carried()
        distance = self._near_fix(poses, present)
        starters = distance < p.e_th_m if carried else np.ones_like(ready)
        rejoin = np.zeros_like(ready)
        if carried:
            self._near_steps = np.where(starters, self._near_steps + 1, 0)
            rejoin = ~self._valid & self._maps.full & (self._near_steps >= p.window)
        ready = ready & starters
        filling = self._pending & self._maps.has_prev & ~self._missed & ~self._maps.full
        waiting = (filling & starters & (4 * self._maps.fill >= 3 * p.window)).any()
        if not (ready | rejoin).any() or waiting:
            return newcomers
        if carried:
            for i in np.flatnonzero(ready).tolist():
                events[i].append(
                    f"compared: window full, e={distance[i]:.3f} m < e_th to the last "
                    "selection carried by odometry"
                )
            for i in np.flatnonzero(rejoin).tolist():
                events[i].append(
                    f"compared: e={distance[i]:.3f} m < e_th to the last selection carried by "
                    f"odometry at each of the last {p.window} steps, no longer known to disagree"
                )
            self._valid |= rejoin
            self._removed &= ~rejoin
        elif self._quorum() > 1:
            group = self._start_group(ready, poses)
            if group is None:
                return newcomers
            size = int(group.sum())
            for i in np.flatnonzero(group).tolist():
                events[i].append(f"compared: window full, one of {size} agreeing maps")
            newcomers = ready & ~group
            for i in np.flatnonzero(newcomers).tolist():
                events[i].append("compared: window full, joins through Algorithm 2")
            self._valid &= ~newcomers
            self._pending &= ~newcomers
            ready = group
        else:
            for i in np.flatnonzero(ready).tolist():
                events[i].append("compared: window full")
        self._pending &= ~ready
        self._reinit = False
        return newcomers

    def _start_group(
        self, ready: NDArray[np.bool_], poses: NDArray[np.float64]
    ) -> NDArray[np.bool_] | None:
        """The largest group of ready maps that agree pairwise (eq. 5 below e_th), if it has
        at least ``start_quorum`` members (capped at the number of maps) and no other group
        is as large; ``None`` otherwise (nothing is confirmed: wait). The candidate groups are
        each ready map's neighbours within e_th, kept where they agree pairwise."""
        p = self.params
        index = np.flatnonzero(ready)
        close = _distances(poses[index], poses[index]) < p.e_th_m
        groups = {tuple(index[row].tolist()) for row in close if close[np.ix_(row, row)].all()}
        if not groups:
            return None
        size = max(len(g) for g in groups)
        largest = [g for g in groups if len(g) == size]
        if size < self._quorum() or len(largest) > 1:
            return None
        group = np.zeros_like(ready)
        group[list(largest[0])] = True
        return group

    def _quorum(self) -> int:
        """Agreeing maps a start needs: ``start_quorum``, capped at the maps that could
        confirm or contradict it (every map but the silent ones: LOST or INITIALIZING with an
        empty window), and at least 1. In paper 000's setting the other conditions' maps are
        often all LOST at the start: the own map then starts as in the paper; a map that only
        reports late or not at all is still waited for."""
        return max(1, min(self.params.start_quorum, len(self.map_names) - int(self._silent.sum())))

    def _select(self, v: NDArray[np.float64]) -> str:
        """Eq. (6): argmin v over the compared maps of M_pos with a fresh pose at this step; a
        tie keeps the current map, else configuration order."""
        pos = np.flatnonzero(self._valid & ~self._pending & ~np.isnan(v))
        best = v[pos].min()
        tied = [self.map_names[i] for i in pos if v[i] == best]
        return self._selected if self._selected in tied else tied[0]

    def _trace(
        self,
        *,
        stamp_ns: int,
        status: SelectionStatus,
        selected: PoseEstimate | None,
        odom_state: InputState,
        odom_estimate: PoseEstimate | None,
        states: list[InputState],
        estimates: list[PoseEstimate | None],
        poses: list[Pose2D | None],
        events: list[list[str]],
        indicators: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]],
    ) -> StepTrace:
        v_list, vd_list, vt_list = (_as_optional_floats(a) for a in indicators)
        fills = self._maps.fill.tolist()
        valid = self._valid.tolist()
        pending = self._pending.tolist()
        maps = {
            name: MapTrace(
                input=states[i],
                window_fill=fills[i],
                v=v_list[i],
                v_d=vd_list[i],
                v_theta=vt_list[i],
                valid=valid[i],
                event="; ".join(events[i]) or None,
                pending=pending[i] and valid[i],
                age_s=_age_s(stamp_ns, estimates[i]),
                pose=poses[i],
            )
            for i, name in enumerate(self.map_names)
        }
        return StepTrace(
            self._step,
            stamp_ns,
            status,
            selected.source if selected is not None else None,
            odom_state,
            maps,
            selected_stamp_ns=selected.stamp_ns if selected is not None else None,
            odom_pose=odom_estimate.pose if odom_state is InputState.OK and odom_estimate else None,
            odom_age_s=_age_s(stamp_ns, odom_estimate),
        )


def _age_s(stamp_ns: int, estimate: PoseEstimate | None) -> float | None:
    """How old (s) ``estimate`` is at ``stamp_ns``; ``None`` when absent."""
    return None if estimate is None else (stamp_ns - estimate.stamp_ns) / 1e9


def _distances(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Eq. (5): planar distances (m) between every pose of ``a`` and of ``b`` (rows x, y, yaw)."""
    return np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])


def _as_optional_floats(values: NDArray[np.float64]) -> list[float | None]:
    """Python floats, ``None`` for NaN."""
    return [None if math.isnan(x) else x for x in values.tolist()]
