"""The example plugin, loaded the way robotstack loads it and driven with a manual clock."""

from __future__ import annotations

import pytest

from robotstack.clock import ManualClock
from robotstack.errors import ConfigError
from robotstack.estimate import Status
from robotstack.geometry import Pose2D
from robotstack.localizer_contract import STEREO_FRAME, LocalizerContext, LocalizerSpec
from robotstack.plugins import PluginManager


def test_entry_point_registers_fixed_pose() -> None:
    manager = PluginManager(environ={"ROBOTSTACK_LOAD_PLUGINS": "example"})
    info = next(p for p in manager.plugins() if p.name == "example")
    assert info.error is None and info.distribution == "robotstack-example"
    assert manager.localizer_plugins()["fixed-pose"].distribution == "robotstack-example"


def test_fixed_pose_reports_its_pose_in_its_frame() -> None:
    import robotstack_example.plugin

    manager = PluginManager(autoload=False, builtins={})
    manager.register(robotstack_example.plugin, name="example")
    clock = ManualClock()
    spec = LocalizerSpec(
        name="dock", plugin="fixed-pose", options={"x": 2.0, "y": 1.0, "frame": "map1"}
    )
    loc = manager.create_localizer(spec, LocalizerContext(clock=clock))
    clock.advance_s(0.1)
    assert loc.update(clock.now_ns(), {STEREO_FRAME: object()}).status is Status.INITIALIZING
    clock.advance_s(0.1)
    estimate = loc.update(clock.now_ns(), {STEREO_FRAME: object()})
    assert estimate.status is Status.OK and estimate.stamp_ns == clock.now_ns()
    assert estimate.pose == Pose2D(2.0, 1.0, 0.0) and estimate.frame == "map1"
    assert estimate.covariance is not None and estimate.covariance[0, 0] == pytest.approx(0.0025)
    assert loc.update(clock.now_ns(), {}).status is Status.LOST
    for bad, message in (("two", "must be a number"), (float("nan"), "must be finite")):
        with pytest.raises(ConfigError, match=f"x: {message}"):
            manager.create_localizer(
                LocalizerSpec(name="bad", plugin="fixed-pose", options={"x": bad}),
                LocalizerContext(clock=clock),
            )
