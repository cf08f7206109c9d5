"""Parameters of the multi-map selector (paper 000, Section II), validated when they are made."""

from __future__ import annotations

from dataclasses import dataclass

from robotstack.clock import seconds_to_ns
from robotstack.config import ConfigView
from robotstack.errors import ConfigError

#: Keys of the ``[selector]`` configuration table.
CONFIG_KEYS = frozenset({"window", "alpha", "e_th_m", "max_age_s"})


def _range_problems(
    window: int, alpha: float, e_th_m: float, max_age_s: float
) -> list[tuple[str, str]]:
    """``(key, message)`` for every parameter outside its range."""
    problems: list[tuple[str, str]] = []
    if isinstance(window, bool) or not isinstance(window, int) or window < 1:
        problems.append(("window", f"must be an integer >= 1, got {window!r}"))
    if not 0.0 <= alpha <= 1.0:  # also rejects NaN
        problems.append(("alpha", f"must be within [0, 1], got {alpha!r}"))
    if not 0.0 < e_th_m < float("inf"):
        problems.append(("e_th_m", f"must be a finite number > 0 (m), got {e_th_m!r}"))
    if not 0.0 < max_age_s < float("inf"):
        problems.append(("max_age_s", f"must be a finite number > 0 (s), got {max_age_s!r}"))
    return problems


@dataclass(frozen=True, slots=True)
class SelectorParams:
    """Selector parameters; the defaults are the paper's (Section III).

    - ``window``: w, the number of per-step pose differences in the mean filter of eq. (1);
      set updates (Algorithms 1 and 2) start once w differences are in the window.
    - ``alpha``: weight of the translation term v_d against the rotation term v_theta, eq. (4).
    - ``e_th_m``: e_th (m), the planar distance between two maps' absolute poses at which one of
      them is taken to be wrong (Algorithms 1 and 2).
    - ``max_age_s``: a pose older than this (s) at a step counts as missing (stale) at that step.
    """

    window: int = 100
    alpha: float = 0.2
    e_th_m: float = 0.2
    max_age_s: float = 0.2

    def __post_init__(self) -> None:
        problems = _range_problems(self.window, self.alpha, self.e_th_m, self.max_age_s)
        if problems:
            key, message = problems[0]
            raise ConfigError(message, source="selector parameters", field=key)

    @property
    def max_age_ns(self) -> int:
        """``max_age_s`` in integer nanoseconds."""
        return seconds_to_ns(self.max_age_s)

    @staticmethod
    def from_config(view: ConfigView) -> SelectorParams:
        """Parameters from a ``[selector]`` table; absent keys take the defaults, unknown keys
        and out-of-range values are errors naming the file and key."""
        view.check_known(CONFIG_KEYS)
        defaults = SelectorParams()
        window = view.get_int("window", defaults.window)
        alpha = view.get_float("alpha", defaults.alpha)
        e_th_m = view.get_float("e_th_m", defaults.e_th_m)
        max_age_s = view.get_float("max_age_s", defaults.max_age_s)
        problems = _range_problems(window, alpha, e_th_m, max_age_s)
        if problems:
            key, message = problems[0]
            raise view.error(key, message)
        return SelectorParams(window=window, alpha=alpha, e_th_m=e_th_m, max_age_s=max_age_s)
