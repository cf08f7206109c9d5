"""Parameters of the multi-map selector (paper 000, Section II), validated when they are made."""

from __future__ import annotations

import enum
from dataclasses import dataclass

from robotstack.clock import seconds_to_ns
from robotstack.config import ConfigView
from robotstack.errors import ConfigError
from robotstack.ranges import COUNT, NON_NEGATIVE, POSITIVE, Range, check_fields

#: Keys of the ``[selector]`` configuration table.
CONFIG_KEYS = frozenset(
    {
        "window",
        "alpha",
        "e_th_m",
        "max_age_s",
        "max_gap_s",
        "on_empty",
        "removal_factor",
        "removal_margin",
        "bridge_gaps",
        "start_quorum",
    }
)


class EmptySetPolicy(enum.Enum):
    """What the selector does when the last compared valid map goes missing."""

    #: Every map not known to disagree with a compared map is valid again, as at the start, and
    #: is compared as soon as its window is full; maps known to disagree stay out.
    REINIT = "reinit"
    #: Every map valid again and every window emptied, odometry's too: a full restart.
    RESTART = "restart"
    #: No valid map until :meth:`MapSelector.reset`.
    HOLD = "hold"


#: The range of each numeric parameter.
RANGES = {
    "window": COUNT,
    "alpha": Range(0.0, 1.0),
    "e_th_m": POSITIVE,
    "max_age_s": POSITIVE,
    "removal_factor": Range(1.0),
    "removal_margin": NON_NEGATIVE,
    "start_quorum": COUNT,
}


@dataclass(frozen=True, slots=True)
class SelectorParams:
    """Selector parameters; the first three defaults are the paper's (Section III).

    - ``window``: w, the number of per-step pose differences in the mean filter of eq. (1);
      a map is compared (Algorithms 1 and 2, eq. 6) once w differences are in its window and
      in the interoceptive one.
    - ``alpha``: weight of the translation term v_d against the rotation term v_theta, eq. (4).
    - ``e_th_m``: e_th (m), the planar distance between two maps' absolute poses at which one of
      them is taken to be wrong (Algorithms 1 and 2).
    - ``max_age_s``: a pose older than this (s) at a step is not fresh: it is not compared and
      not selected at that step.
    - ``max_gap_s``: a map (or the odometry) whose newest pose is older than ``max_age_s`` but
      not older than this (s) is *late*: it keeps its window and its place in M_pos, and the
      difference from its last pose to its next fresh one fills the window. Older, it has gone
      missing (stale): its window restarts and it leaves M_pos. At or below ``max_age_s`` no
      pose is ever late. ``None`` (the default): 1.5 times ``max_age_s`` (:attr:`gap_s`).
    - ``on_empty``: what happens when every compared valid map has gone missing.
    - ``removal_factor``, ``removal_margin``: Algorithm 1 removes a map only when its v exceeds
      the other map's v by this factor and by this margin (v's unit); 1 and 0 are the paper's
      rule (any larger v).
    - ``bridge_gaps``: a map that goes missing (LOST, stale, absent) for fewer than w/2 steps
      keeps its window when its first pose back is within ``e_th_m`` of its last pose carried
      across the gap by the odometry's motion (it did not relocalize elsewhere): the gap's
      slots hold no motion and the pose back is differenced with the last one, as for a late
      pose. It still leaves M_pos while missing and returns through Algorithm 2 (or, after a
      re-initialization, starts the comparison if it is near the carried selection) at once,
      instead of after w fresh differences. ``False``: every gap restarts the window.
    - ``start_quorum``: at the start (and after a restart) the comparison begins only when at
      least this many maps with full windows agree (pairwise e below ``e_th_m``); the largest
      such group starts, and only if no other group is as large; the other maps join through
      Algorithm 2. A lone map has nothing to be compared with, so it is not selected on its
      own while another map could still confirm or contradict it. Capped at the number of
      maps not LOST (or INITIALIZING) throughout their window; 1 is the paper's start (every
      map with a full window starts and they meet in Algorithm 1).
    """

    window: int = 100
    alpha: float = 0.2
    e_th_m: float = 0.2
    max_age_s: float = 0.2
    max_gap_s: float | None = None
    on_empty: EmptySetPolicy = EmptySetPolicy.REINIT
    removal_factor: float = 1.0
    removal_margin: float = 0.0
    bridge_gaps: bool = True
    start_quorum: int = 2

    def __post_init__(self) -> None:
        check_fields(self, RANGES)
        if self.max_gap_s is not None:
            check_fields(self, {"max_gap_s": NON_NEGATIVE})
        if not isinstance(self.on_empty, EmptySetPolicy):
            raise ConfigError(f"must be an EmptySetPolicy, got {self.on_empty!r}", field="on_empty")
        if not isinstance(self.bridge_gaps, bool):
            raise ConfigError(
                f"must be true or false, got {self.bridge_gaps!r}", field="bridge_gaps"
            )

    @property
    def max_age_ns(self) -> int:
        """``max_age_s`` in integer nanoseconds."""
        return seconds_to_ns(self.max_age_s)

    @property
    def gap_s(self) -> float:
        """Pose age (s) up to which a pose older than ``max_age_s`` is late: ``max_gap_s``, or
        1.5 times ``max_age_s`` when unset (with ``max_age_s`` at 1.5 frame periods, one
        dropped frame is late, two are a gap)."""
        return self.max_gap_s if self.max_gap_s is not None else 1.5 * self.max_age_s

    @property
    def max_gap_ns(self) -> int:
        """:attr:`gap_s` in integer nanoseconds."""
        return seconds_to_ns(self.gap_s)

    @staticmethod
    def from_config(view: ConfigView) -> SelectorParams:
        """Parameters from a ``[selector]`` table; absent keys take the defaults, unknown keys
        and out-of-range values are errors naming the file and key."""
        view.check_known(CONFIG_KEYS)
        defaults = SelectorParams()
        on_empty_text = view.get_str("on_empty", defaults.on_empty.value)
        choices = [p.value for p in EmptySetPolicy]
        if on_empty_text not in choices:
            raise view.error(
                "on_empty", f"must be one of {', '.join(choices)}, got {on_empty_text!r}"
            )
        return view.build(
            SelectorParams,
            window=view.get_int("window", defaults.window),
            alpha=view.get_float("alpha", defaults.alpha),
            e_th_m=view.get_float("e_th_m", defaults.e_th_m),
            max_age_s=view.get_float("max_age_s", defaults.max_age_s),
            max_gap_s=view.get_float("max_gap_s") if "max_gap_s" in view.data else None,
            on_empty=EmptySetPolicy(on_empty_text),
            removal_factor=view.get_float("removal_factor", defaults.removal_factor),
            removal_margin=view.get_float("removal_margin", defaults.removal_margin),
            bridge_gaps=view.get_bool("bridge_gaps", defaults.bridge_gaps),
            start_quorum=view.get_int("start_quorum", defaults.start_quorum),
        )
