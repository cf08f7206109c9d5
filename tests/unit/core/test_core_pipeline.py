from __future__ import annotations

from collections.abc import Mapping

import pytest

from robotstack import hookimpl
from robotstack.clock import ManualClock
from robotstack.errors import PluginError
from robotstack.estimate import PoseEstimate, Status
from robotstack.geometry import Pose2D
from robotstack.localizer_contract import (
    STEREO_FRAME,
    WHEEL_ODOMETRY,
    LocalizerContext,
    LocalizerKind,
    LocalizerSpec,
    RegisterInput,
    RegisterLocalizer,
)
from robotstack.plugins import PluginManager
from robotstack.runtime.pipeline import LocalizationPipeline


class Counting:
    """A plugin whose derived input counts how often it is computed."""

    def __init__(self) -> None:
        self.derivations = 0

    @hookimpl
    def robotstack_register_inputs(self, register: RegisterInput) -> None:
        def factory(ctx: LocalizerContext):  # type: ignore[no-untyped-def]
            def derive(inputs: Mapping[str, object]) -> object:
                self.derivations += 1
                if inputs[STEREO_FRAME] == "bad":
                    raise ValueError("cannot extract")
                return f"features({inputs[STEREO_FRAME]})"

            return derive

        register("features", description="f", requires=(STEREO_FRAME,), factory=factory)

    @hookimpl
    def robotstack_register_localizers(self, register: RegisterLocalizer) -> None:
        register("vis", Echo, kind=LocalizerKind.MAP, inputs=("features",), description="v")
        register(
            "odo", Echo, kind=LocalizerKind.INTEROCEPTIVE, inputs=(WHEEL_ODOMETRY,), description="o"
        )


class Echo:
    def __init__(self, spec: LocalizerSpec, context: LocalizerContext) -> None:
        self.name = spec.name
        self.frame = spec.name
        self.got: list[Mapping[str, object]] = []

    def update(self, stamp_ns: int, inputs: Mapping[str, object]) -> PoseEstimate:
        self.got.append(dict(inputs))
        return PoseEstimate(stamp_ns, self.name, self.frame, Status.OK, Pose2D(0, 0, 0))

    def reset(self, initial_pose: Pose2D | None = None) -> None:
        pass


def _pipeline(plugin: Counting, names: list[tuple[str, str]]) -> LocalizationPipeline:
    manager = PluginManager(autoload=False, builtins={})
    manager.register(plugin, name="counting")
    specs = [LocalizerSpec(name=n, plugin=p) for n, p in names]
    return LocalizationPipeline(
        manager=manager, specs=specs, context=LocalizerContext(clock=ManualClock())
    )


def test_derived_input_computed_once_for_many_localizers() -> None:
    plugin = Counting()
    pipe = _pipeline(plugin, [("m1", "vis"), ("m2", "vis"), ("m3", "vis"), ("odom", "odo")])
    out = pipe.process(10, {STEREO_FRAME: "frame7"})
    assert plugin.derivations == 1
    assert sorted(out) == ["m1", "m2", "m3"]
    inner = pipe.localizers["m2"].inner
    assert inner.got == [{"features": "features(frame7)"}]  # type: ignore[attr-defined]
    out = pipe.process(20, {WHEEL_ODOMETRY: "ticks"})
    assert list(out) == ["odom"] and plugin.derivations == 1
    assert pipe.names(LocalizerKind.MAP) == ["m1", "m2", "m3"]


def test_failing_deriver_is_counted_and_its_consumers_are_lost_with_its_error() -> None:
    plugin = Counting()
    pipe = _pipeline(plugin, [("m1", "vis"), ("m2", "vis"), ("odom", "odo")])
    out = pipe.process(10, {STEREO_FRAME: "bad", WHEEL_ODOMETRY: "ticks"})
    state = pipe.derivers["features"]
    assert state.errors == 1 and state.last_error is not None
    assert sorted(out) == ["m1", "m2", "odom"]
    for name in ("m1", "m2"):
        assert out[name].status is Status.LOST and out[name].source == name
        assert state.last_error in (out[name].error or "")
        assert pipe.localizers[name].last_estimate is out[name]
        assert pipe.localizers[name].errors == 0  # the localizer itself did not fail
        assert pipe.localizers[name].inner.got == []  # type: ignore[attr-defined]
    assert out["odom"].ok  # a localizer that does not need the failed input goes on
    assert set(pipe.failed_inputs) == {"features"}
    assert sorted(pipe.process(20, {STEREO_FRAME: "frame"})) == ["m1", "m2"]
    assert pipe.failed_inputs == {}


def test_unused_derived_input_not_built() -> None:
    plugin = Counting()
    pipe = _pipeline(plugin, [("odom", "odo")])
    assert dict(pipe.derivers) == {}
    pipe.process(10, {STEREO_FRAME: "frame"})
    assert plugin.derivations == 0


def test_duplicate_and_unknown_names_rejected() -> None:
    with pytest.raises(PluginError, match="unique"):
        _pipeline(Counting(), [("m1", "vis"), ("m1", "vis")])
    with pytest.raises(PluginError, match="not registered"):
        _pipeline(Counting(), [("m1", "lidar")])
