from __future__ import annotations

from collections.abc import Mapping

from robotstack.estimate import PoseEstimate, Status
from robotstack.geometry import Pose2D
from robotstack.localizer_contract import LocalizerKind
from robotstack.localizers.isolation import IsolatedLocalizer


class Flaky:
    name = "flaky"
    frame = "map1"

    def __init__(self) -> None:
        self.seen: list[set[str]] = []
        self.fail = False
        self.wrong = False

    def update(self, stamp_ns: int, inputs: Mapping[str, object]) -> PoseEstimate:
        self.seen.append(set(inputs))
        if self.fail:
            raise RuntimeError("sensor exploded")
        if self.wrong:
            return PoseEstimate(stamp_ns, "someone-else", "map1", Status.OK, Pose2D(0, 0, 0))
        return PoseEstimate(stamp_ns, self.name, self.frame, Status.OK, Pose2D(1, 0, 0))

    def reset(self, initial_pose: Pose2D | None = None) -> None:
        raise ValueError("cannot reset")


def test_raising_localizer_becomes_lost_with_error_and_count() -> None:
    inner = Flaky()
    loc = IsolatedLocalizer(inner, kind=LocalizerKind.MAP, inputs=("a",))
    assert loc.update(1, {"a": 1, "b": 2}).ok
    assert inner.seen == [{"a"}]
    inner.fail = True
    est = loc.update(2, {"a": 1})
    assert est.status is Status.LOST and est.error is not None and "sensor exploded" in est.error
    assert loc.errors == 1 and loc.last_estimate is est
    inner.fail = False
    inner.wrong = True
    assert loc.update(3, {"a": 1}).status is Status.LOST
    assert loc.errors == 2
    loc.reset()
    assert loc.errors == 3 and loc.last_error is not None and "cannot reset" in loc.last_error


def test_an_ok_estimate_with_a_pose_that_is_not_finite_becomes_lost() -> None:
    """Pose2D refuses NaN when built; a plugin that gets past that is isolated like a raising
    one (the NaN never reaches the selector)."""

    class Sneaky(Flaky):
        def update(self, stamp_ns: int, inputs: Mapping[str, object]) -> PoseEstimate:
            pose = Pose2D(1.0, 0.0, 0.0)
            object.__setattr__(pose, "yaw", float("inf"))
            return PoseEstimate(stamp_ns, self.name, self.frame, Status.OK, pose)

    loc = IsolatedLocalizer(Sneaky(), kind=LocalizerKind.MAP, inputs=("a",))
    estimate = loc.update(1, {"a": 1})
    assert estimate.status is Status.LOST and estimate.pose is None
    assert estimate.error is not None and "not finite" in estimate.error
    assert loc.errors == 1
