"""The demo's gap injector (``--inject-gaps``): what it hands to the selector, frame by frame."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pytest

from robotstack.errors import ConfigError
from robotstack.estimate import PoseEstimate, Status
from robotstack.geometry import Pose2D
from robotstack.runtime.demo.gaps import LOST_ERROR, GapInjector
from robotstack.runtime.demo.settings import quick
from robotstack.stereo import StereoFrame

NAMES = ("map1", "map2", "map3", "map4")
PERIOD_S = 0.34
MAX_AGE_S = 0.5


class _Maps:
    """Every map OK at the frame's stamp, x = the stamp in s."""

    def localize(self, stamp_ns: int, frame: StereoFrame) -> Mapping[str, PoseEstimate]:
        pose = Pose2D(stamp_ns / 1e9, 0.0, 0.0)
        return {n: PoseEstimate(stamp_ns, n, "map", Status.OK, pose) for n in NAMES}

    def close(self) -> None:
        """Nothing to release."""


def _drive(
    seed: int, frames: int = 400
) -> tuple[GapInjector, list[tuple[int, dict[str, PoseEstimate]]]]:
    injector = GapInjector(
        _Maps(),
        NAMES,
        seed=seed,
        frame_period_s=PERIOD_S,
        max_age_s=MAX_AGE_S,
        warmup_s=5.0,
        horizon_s=frames * PERIOD_S,
    )
    frame = StereoFrame.__new__(StereoFrame)  # never read by _Maps
    out = []
    for k in range(frames):
        stamp = round(k * PERIOD_S * 1e9)
        out.append((stamp, dict(injector.localize(stamp, frame))))
    return injector, out


def test_stamps_never_run_back_and_late_ages_fall_both_sides_of_max_age() -> None:
    injector, steps = _drive(seed=7)
    ages: list[float] = []
    for name in NAMES:
        last = -1
        for stamp, estimates in steps:
            e = estimates[name]
            assert last <= e.stamp_ns <= stamp
            last = e.stamp_ns
            if e.ok and e.stamp_ns < stamp:
                ages.append((stamp - e.stamp_ns) / 1e9)
    assert any(a <= MAX_AGE_S for a in ages) and any(a > MAX_AGE_S for a in ages)
    within = sum(c["late_within_steps"] for c in injector.counts.values())
    beyond = sum(c["late_beyond_steps"] for c in injector.counts.values())
    assert within == sum(a <= MAX_AGE_S for a in ages)
    assert beyond == sum(a > MAX_AGE_S for a in ages)


def test_every_map_is_lost_together_in_the_common_stretches_after_the_warmup() -> None:
    injector, steps = _drive(seed=3)
    first_start, first_end = injector.common[0]
    assert first_start >= 5.0 and 0.5 <= first_end - first_start <= 2.0
    together = [
        stamp
        for stamp, estimates in steps
        if all(
            estimates[n].status is Status.LOST and estimates[n].error == LOST_ERROR for n in NAMES
        )
    ]
    assert together and len(together) >= injector.common_steps
    assert min(together) / 1e9 >= first_start
    lost = {n: sum(not est[n].ok for _, est in steps) for n in NAMES}
    assert lost == {n: injector.counts[n]["lost_steps"] for n in NAMES}
    # each map also has stretches of its own: it is LOST more often than all of them together
    assert all(v > injector.common_steps for v in lost.values())


def test_the_same_seed_injects_the_same_gaps() -> None:
    _, a = _drive(seed=11, frames=120)
    _, b = _drive(seed=11, frames=120)
    _, c = _drive(seed=12, frames=120)
    assert a == b
    assert a != c


def test_demo_settings_check_the_selector_options() -> None:
    settings = quick().replace(selector_on_empty="hold", removal_margin=0.001, inject_gaps=True)
    assert settings.selector_params().removal_margin == 0.001
    with pytest.raises(ConfigError, match="on_empty"):
        quick().replace(selector_on_empty="guess")
    with pytest.raises(ConfigError, match="removal_factor"):
        quick().replace(removal_factor=0.5)
    with pytest.raises(ConfigError, match="removal_margin"):
        quick().replace(removal_margin=float("nan"))
    assert np.isclose(quick().selector_max_age_s, 0.5)
