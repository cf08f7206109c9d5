"""The plugin manager: a typed facade over pluggy, so no other code calls ``pm.hook.*``.

Built-in plugins and third-party plugins (entry-point group ``robotstack``) go through the same
hooks. Loading is isolated: a plugin that fails to import or to register is reported by name and
skipped, never fatal.

Environment:
- ``ROBOTSTACK_DISABLE_PLUGIN_AUTOLOAD`` (any non-empty value but ``0``): load no entry points.
- ``ROBOTSTACK_LOAD_PLUGINS``: comma-separated entry-point names to load, and only those; an empty
  value loads none.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import os
import traceback
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import ModuleType

import pluggy

from robotstack.errors import PluginError
from robotstack.localizers import hookspecs
from robotstack.localizers.contract import (
    BUILTIN_INPUTS,
    NAME_PATTERN,
    InputDeriverFactory,
    InputType,
    LocalizerContext,
    LocalizerFactory,
    LocalizerKind,
    LocalizerPlugin,
    LocalizerSpec,
)

ENTRY_POINT_GROUP = "robotstack"

#: Built-in plugins (name -> module), registered through the same hooks as third-party ones.
BUILTIN_PLUGIN_MODULES: Mapping[str, str] = {
    "wheel-odometry": "robotstack.localizers.wheel_odometry",
    "visual-sparse-map": "robotstack.localizers.visual.plugin",
    "zenoh-remote": "robotstack.localizers.zenoh_remote",
}


@dataclass
class PluginInfo:
    """What ``robotstack plugins`` shows about one plugin."""

    name: str
    version: str | None
    distribution: str | None
    hooks: list[str] = field(default_factory=list)
    error: str | None = None
    builtin: bool = False


@dataclass
class _Registration:
    plugin_name: str
    localizers: dict[str, LocalizerPlugin] = field(default_factory=dict)
    inputs: dict[str, InputType] = field(default_factory=dict)


class PluginManager:
    """Loads plugins and collects what they register.

    ``environ`` defaults to ``os.environ``; tests pass their own. ``autoload=False`` skips entry
    points whatever the environment says (for tests that register plugins by hand).
    """

    def __init__(
        self,
        *,
        environ: Mapping[str, str] | None = None,
        autoload: bool = True,
        builtins: Mapping[str, str] = BUILTIN_PLUGIN_MODULES,
    ) -> None:
        self._pm = pluggy.PluginManager(hookspecs.PROJECT_NAME)
        self._pm.add_hookspecs(hookspecs)
        self._environ = os.environ if environ is None else environ
        self._infos: dict[str, PluginInfo] = {}
        # registration order: pluggy keeps plugins in a set, and the first to claim a name wins
        self._registered: list[tuple[str, object]] = []
        self._localizers: dict[str, LocalizerPlugin] | None = None
        self._inputs: dict[str, InputType] | None = None
        self.registration_errors: list[str] = []
        for name, module_name in builtins.items():
            self._load_builtin(name, module_name)
        if autoload and self._autoload_enabled():
            self._load_entry_points()

    # -- loading ---------------------------------------------------------------------------

    def _autoload_enabled(self) -> bool:
        value = self._environ.get("ROBOTSTACK_DISABLE_PLUGIN_AUTOLOAD", "")
        return value in ("", "0")

    def _load_builtin(self, name: str, module_name: str) -> None:
        info = PluginInfo(name=name, version=None, distribution="robotstack", builtin=True)
        try:
            module = importlib.import_module(module_name)
            self.register(module, name=name, info=info)
        except Exception as exc:  # isolate: a broken built-in must not take the host down
            info.error = _describe(exc)
            self._infos[name] = info

    def _load_entry_points(self) -> None:
        only = self._environ.get("ROBOTSTACK_LOAD_PLUGINS")
        wanted = None if only is None else {n.strip() for n in only.split(",") if n.strip()}
        for entry_point in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
            if wanted is not None and entry_point.name not in wanted:
                continue
            dist = entry_point.dist
            info = PluginInfo(
                name=entry_point.name,
                version=dist.version if dist is not None else None,
                distribution=dist.metadata["Name"] if dist is not None else None,
            )
            try:
                loaded = entry_point.load()
                self.register(loaded, name=entry_point.name, info=info)
            except Exception as exc:  # isolate: report the broken plugin by name, go on
                info.error = _describe(exc)
                self._infos[entry_point.name] = info

    def register(self, plugin: object, *, name: str, info: PluginInfo | None = None) -> None:
        """Register a plugin object (a module or an instance with hook implementations)."""
        if name in self._infos and self._infos[name].error is None:
            raise PluginError(f"a plugin named {name!r} is already registered")
        self._pm.register(plugin, name=name)
        self._registered.append((name, plugin))
        info = info or PluginInfo(name=name, version=None, distribution=None)
        info.hooks = sorted(caller.name for caller in (self._pm.get_hookcallers(plugin) or []))
        if isinstance(plugin, ModuleType) and info.version is None:
            info.version = getattr(plugin, "__version__", None)
        self._infos[name] = info
        self._localizers = None
        self._inputs = None

    # -- queries ---------------------------------------------------------------------------

    def plugins(self) -> list[PluginInfo]:
        """Every plugin seen, loaded or failed, in load order."""
        return list(self._infos.values())

    def localizer_plugins(self) -> dict[str, LocalizerPlugin]:
        """Localizer types by name, collected once from every plugin."""
        if self._localizers is None:
            self._collect()
        assert self._localizers is not None
        return dict(self._localizers)

    def input_types(self) -> dict[str, InputType]:
        """Input types by name: the built-in raw ones and every registered derived one."""
        if self._inputs is None:
            self._collect()
        assert self._inputs is not None
        return dict(self._inputs)

    def create_localizer(self, spec: LocalizerSpec, context: LocalizerContext) -> object:
        """Build one localizer instance from a configuration entry."""
        plugins = self.localizer_plugins()
        if spec.plugin not in plugins:
            known = ", ".join(sorted(plugins)) or "none"
            raise PluginError(
                f"{spec.source}: localizer {spec.name!r} asks for plugin {spec.plugin!r}, "
                f"which is not registered (known: {known})"
            )
        return plugins[spec.plugin].factory(spec, context)

    def _collect(self) -> None:
        localizers: dict[str, LocalizerPlugin] = {}
        inputs: dict[str, InputType] = {i.name: i for i in BUILTIN_INPUTS}
        self.registration_errors = []
        for plugin_name, plugin in self._registered:
            reg = _Registration(plugin_name)
            info = self._infos.get(plugin_name)
            distribution = info.distribution if info else None
            try:
                self._call_one(
                    plugin, "robotstack_register_inputs", _InputRegistrar(reg, inputs, distribution)
                )
                self._call_one(
                    plugin,
                    "robotstack_register_localizers",
                    _LocalizerRegistrar(reg, localizers, distribution),
                )
            except Exception as exc:  # isolate a plugin whose registration hook raises
                message = f"plugin {plugin_name!r}: {_describe(exc)}"
                self.registration_errors.append(message)
                if info is not None:
                    info.error = message
                continue
            inputs.update(reg.inputs)
            localizers.update(reg.localizers)
        for loc in localizers.values():
            missing = [name for name in loc.inputs if name not in inputs]
            if missing:
                self.registration_errors.append(
                    f"localizer {loc.name!r} declares unknown inputs {missing}"
                )
        self._localizers = {
            n: loc for n, loc in localizers.items() if all(i in inputs for i in loc.inputs)
        }
        self._inputs = inputs

    def _call_one(self, plugin: object, hook_name: str, registrar: object) -> None:
        hook = getattr(self._pm.hook, hook_name)
        impls = [impl for impl in hook.get_hookimpls() if impl.plugin is plugin]
        for impl in impls:
            impl.function(registrar)


class _LocalizerRegistrar:
    def __init__(
        self,
        reg: _Registration,
        existing: Mapping[str, LocalizerPlugin],
        distribution: str | None,
    ) -> None:
        self._reg = reg
        self._existing = existing
        self._distribution = distribution

    def __call__(
        self,
        name: str,
        factory: LocalizerFactory,
        *,
        kind: LocalizerKind,
        inputs: tuple[str, ...],
        description: str,
    ) -> None:
        _check_name(name, "localizer")
        if name in self._existing or name in self._reg.localizers:
            raise PluginError(f"localizer name {name!r} is already registered")
        if not isinstance(kind, LocalizerKind):
            raise PluginError(f"localizer {name!r}: kind must be a LocalizerKind")
        if not callable(factory):
            raise PluginError(f"localizer {name!r}: factory is not callable")
        if not inputs:
            raise PluginError(f"localizer {name!r} declares no inputs")
        self._reg.localizers[name] = LocalizerPlugin(
            name, factory, kind, tuple(inputs), description, self._distribution
        )


class _InputRegistrar:
    def __init__(
        self,
        reg: _Registration,
        existing: Mapping[str, InputType],
        distribution: str | None,
    ) -> None:
        self._reg = reg
        self._existing = existing
        self._distribution = distribution

    def __call__(
        self,
        name: str,
        *,
        description: str,
        requires: tuple[str, ...],
        factory: InputDeriverFactory,
    ) -> None:
        _check_name(name, "input")
        if name in self._existing or name in self._reg.inputs:
            raise PluginError(f"input name {name!r} is already registered")
        if not requires:
            raise PluginError(f"derived input {name!r} must require at least one input")
        self._reg.inputs[name] = InputType(
            name, description, tuple(requires), factory, self._distribution
        )


def _check_name(name: str, what: str) -> None:
    if not isinstance(name, str) or not NAME_PATTERN.match(name):
        raise PluginError(f"{what} name {name!r} must match {NAME_PATTERN.pattern}")


def _describe(exc: BaseException) -> str:
    last = traceback.extract_tb(exc.__traceback__)[-1:] if exc.__traceback__ else []
    where = f" (at {last[0].filename}:{last[0].lineno})" if last else ""
    return f"{type(exc).__name__}: {exc}{where}"
