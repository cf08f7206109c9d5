"""The plugin manager: registration, validation, isolation, entry points, environment switches,
and the meta-tests that every hook is documented and tested."""

from __future__ import annotations

import inspect
import textwrap
from collections.abc import Generator, Mapping
from pathlib import Path

import pytest

from robotstack import hookimpl, hookspecs
from robotstack.errors import PluginError
from robotstack.estimate import PoseEstimate, Status
from robotstack.geometry import Pose2D
from robotstack.localizer_contract import (
    STEREO_FRAME,
    LocalizerContext,
    LocalizerKind,
    LocalizerSpec,
    RegisterInput,
    RegisterLocalizer,
)
from robotstack.plugins import PluginManager

PROJECT_ROOT = Path(__file__).resolve().parents[3]


class _Fixed:
    def __init__(self, spec: LocalizerSpec, context: LocalizerContext) -> None:
        self.name = spec.name
        self.frame = str(spec.options.get("frame", spec.name))
        self._clock = context.clock

    def update(self, stamp_ns: int, inputs: Mapping[str, object]) -> PoseEstimate:
        return PoseEstimate(stamp_ns, self.name, self.frame, Status.OK, Pose2D(1, 2, 0))

    def reset(self, initial_pose: Pose2D | None = None) -> None:
        pass


class GoodPlugin:
    @hookimpl
    def robotstack_register_inputs(self, register: RegisterInput) -> None:
        register(
            "edges",
            description="edge map",
            requires=(STEREO_FRAME,),
            factory=lambda ctx: lambda inputs: "edges!",
        )

    @hookimpl
    def robotstack_register_localizers(self, register: RegisterLocalizer) -> None:
        register(
            "fixed", _Fixed, kind=LocalizerKind.MAP, inputs=("edges",), description="always (1, 2)"
        )


class DuplicatePlugin:
    @hookimpl
    def robotstack_register_localizers(self, register: RegisterLocalizer) -> None:
        register(
            "fixed", _Fixed, kind=LocalizerKind.MAP, inputs=(STEREO_FRAME,), description="clash"
        )


class BadNamePlugin:
    @hookimpl
    def robotstack_register_localizers(self, register: RegisterLocalizer) -> None:
        register(
            "Bad Name!", _Fixed, kind=LocalizerKind.MAP, inputs=(STEREO_FRAME,), description="x"
        )


class UnknownInputPlugin:
    @hookimpl
    def robotstack_register_localizers(self, register: RegisterLocalizer) -> None:
        register(
            "needs-lidar", _Fixed, kind=LocalizerKind.MAP, inputs=("lidar_scan",), description="x"
        )


class MisspelledHookPlugin:
    @hookimpl
    def robotstack_register_localizer(self, register: RegisterLocalizer) -> None:  # no "s"
        raise AssertionError("a hook that does not exist must never be called")


class WrapperPlugin:
    """Wraps every plugin's localizer registration (a pluggy new-style wrapper)."""

    def __init__(self) -> None:
        self.calls = 0

    @hookimpl(wrapper=True)
    def robotstack_register_localizers(self, register: RegisterLocalizer) -> Generator[None]:
        self.calls += 1
        return (yield)


def _manager(*plugins: tuple[str, object]) -> PluginManager:
    manager = PluginManager(autoload=False, builtins={})
    for name, plugin in plugins:
        manager.register(plugin, name=name)
    return manager


def test_registers_localizer_and_derived_input(clock: object) -> None:
    manager = _manager(("good", GoodPlugin()))
    localizers = manager.localizer_plugins()
    assert list(localizers) == ["fixed"]
    assert manager.input_types()["edges"].requires == (STEREO_FRAME,)
    spec = LocalizerSpec(name="m1", plugin="fixed", options={"frame": "map"})
    loc = manager.create_localizer(spec, LocalizerContext(clock=clock))  # type: ignore[arg-type]
    assert loc.update(5, {}).pose == Pose2D(1, 2, 0)  # type: ignore[attr-defined]
    info = {i.name: i for i in manager.plugins()}["good"]
    assert info.hooks == ["robotstack_register_inputs", "robotstack_register_localizers"]


def test_duplicate_name_rejected_and_reported() -> None:
    manager = _manager(("good", GoodPlugin()), ("dup", DuplicatePlugin()))
    localizers = manager.localizer_plugins()
    assert localizers["fixed"].description == "always (1, 2)"
    assert any("dup" in e and "already registered" in e for e in manager.registration_errors)


def test_invalid_name_and_unknown_input_rejected() -> None:
    manager = _manager(("bad", BadNamePlugin()), ("unk", UnknownInputPlugin()))
    assert manager.localizer_plugins() == {}
    errors = " ".join(manager.registration_errors)
    assert "must match" in errors and "lidar_scan" in errors


def test_unknown_plugin_in_config_is_a_clear_error(clock: object) -> None:
    manager = _manager(("good", GoodPlugin()))
    spec = LocalizerSpec(name="m1", plugin="nope", source="robot.toml")
    with pytest.raises(Exception, match=r"robot\.toml: localizer 'm1' asks for plugin 'nope'"):
        manager.create_localizer(spec, LocalizerContext(clock=clock))  # type: ignore[arg-type]


def test_misspelled_hook_is_rejected_by_name() -> None:
    manager = _manager(("good", GoodPlugin()))
    with pytest.raises(PluginError, match=r"plugin 'typo'.*robotstack_register_localizer\b"):
        manager.register(MisspelledHookPlugin(), name="typo")
    assert [i.name for i in manager.plugins()] == ["good"]
    assert list(manager.localizer_plugins()) == ["fixed"]


def test_misspelled_hook_in_a_builtin_is_reported_like_a_broken_plugin(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "rs_typo_plugin.py").write_text(
        textwrap.dedent("""
        from robotstack import hookimpl
        @hookimpl
        def robotstack_register_localizer(register):
            raise AssertionError("never called")
    """)
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    manager = PluginManager(autoload=False, builtins={"typo": "rs_typo_plugin"})
    (info,) = manager.plugins()
    assert info.name == "typo" and info.error is not None
    assert "unknown hook 'robotstack_register_localizer'" in info.error
    assert manager.localizer_plugins() == {}


def test_hooks_are_called_through_pluggy_so_wrappers_apply() -> None:
    wrapper = WrapperPlugin()
    manager = _manager(("wrap", wrapper), ("good", GoodPlugin()), ("bad", BadNamePlugin()))
    assert list(manager.localizer_plugins()) == ["fixed"]
    assert wrapper.calls == 2  # once around each plugin's own registration
    assert any("'bad'" in e and "must match" in e for e in manager.registration_errors)


def test_hookimpl_is_exported_at_the_top_level() -> None:
    import robotstack

    assert robotstack.hookimpl is hookimpl
    assert "hookimpl" in robotstack.__all__


def test_broken_builtin_is_reported_not_fatal() -> None:
    manager = PluginManager(autoload=False, builtins={"ghost": "robotstack.does_not_exist"})
    (info,) = manager.plugins()
    assert info.error is not None and "ModuleNotFoundError" in info.error
    assert manager.localizer_plugins() == {}


def _fake_distribution(root: Path) -> None:
    """Two entry points in group robotstack: one working, one whose import raises."""
    (root / "rs_good_plugin.py").write_text(
        textwrap.dedent("""
        from robotstack import hookimpl
        from robotstack.localizer_contract import LocalizerKind, STEREO_FRAME
        __version__ = "1.2.3"
        @hookimpl
        def robotstack_register_localizers(register):
            register("from-entry-point", lambda spec, ctx: None, kind=LocalizerKind.MAP,
                     inputs=(STEREO_FRAME,), description="ep")
    """)
    )
    (root / "rs_broken_plugin.py").write_text("raise RuntimeError('broken on import')\n")
    dist = root / "rs_fake_plugins-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: rs-fake-plugins\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(
        "[robotstack]\ngood = rs_good_plugin\nbroken = rs_broken_plugin\n"
    )


def test_entry_points_loaded_and_broken_one_isolated(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    _fake_distribution(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    manager = PluginManager(environ={}, builtins={})
    infos = {i.name: i for i in manager.plugins()}
    assert infos["good"].error is None and infos["good"].distribution == "rs-fake-plugins"
    assert infos["broken"].error is not None and "broken on import" in infos["broken"].error
    assert "from-entry-point" in manager.localizer_plugins()


def test_environment_switches(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _fake_distribution(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    off = PluginManager(environ={"ROBOTSTACK_DISABLE_PLUGIN_AUTOLOAD": "1"}, builtins={})
    assert off.plugins() == []
    only_good = PluginManager(environ={"ROBOTSTACK_LOAD_PLUGINS": "good"}, builtins={})
    assert [i.name for i in only_good.plugins()] == ["good"]
    none = PluginManager(environ={"ROBOTSTACK_LOAD_PLUGINS": ""}, builtins={})
    assert none.plugins() == []


def _hook_names() -> list[str]:
    return [
        name
        for name, _ in inspect.getmembers(hookspecs, inspect.isfunction)
        if name.startswith("robotstack_")
    ]


def test_meta_every_hook_has_a_docstring() -> None:
    names = _hook_names()
    assert names, "no hooks found"
    for name in names:
        doc = inspect.getdoc(getattr(hookspecs, name)) or ""
        assert "Called" in doc and "Return" in doc, (
            f"{name} must say when it is called and what it returns"
        )


def test_meta_every_hook_is_documented_in_plugin_guide() -> None:
    guide = (PROJECT_ROOT / "docs" / "plugins.md").read_text()
    for name in _hook_names():
        assert f"## `{name}" in guide or f"### `{name}" in guide, (
            f"{name} missing from docs/plugins.md"
        )


def test_meta_every_hook_is_tested() -> None:
    """GoodPlugin implements every hook and test_registers_localizer_and_derived_input checks
    each one's effect; a new hook without a test implementation fails here."""
    implemented = {name for name in dir(GoodPlugin) if name.startswith("robotstack_")}
    assert implemented == set(_hook_names())
