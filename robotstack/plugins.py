"""The plugin manager: a typed facade over pluggy, so no other code calls ``pm.hook.*``.

Built-in plugins and third-party plugins (entry-point group ``robotstack``) go through the same
hooks (:mod:`robotstack.hookspecs`). Loading is isolated: a plugin that fails to import, that
implements a hook robotstack does not have (pluggy's ``check_pending``: a misspelled hook name), or
whose registration hook raises is reported by name and skipped, never fatal.

Each plugin's registration hooks are called through pluggy's hook caller with the other plugins'
implementations left out (``subset_hook_caller``; wrappers stay), so hookwrappers and pluggy's
tracing apply, and a plugin that raises loses only its own registrations.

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

from robotstack import hookspecs
from robotstack.errors import PluginError
from robotstack.localizer_contract import (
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
    "wheel-gyro-odometry": "robotstack.localizers.wheel_gyro_odometry",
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
        """Register a plugin object (a module or an instance with hook implementations).

        Raises :class:`PluginError`, and registers nothing, when the name is taken or the plugin
        implements a ``robotstack_*`` hook that does not exist."""
        if name in self._infos and self._infos[name].error is None:
            raise PluginError(f"a plugin named {name!r} is already registered")
        self._pm.register(plugin, name=name)
        try:
            # every earlier plugin passed this check, so only this one can be pending
            self._pm.check_pending()
        except pluggy.PluginValidationError as exc:
            self._pm.unregister(plugin)
            raise PluginError(f"plugin {name!r}: {exc} (misspelled?)") from None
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
            info = self._infos.get(plugin_name)
            registrar = _Registrar(localizers, inputs, info.distribution if info else None)
            try:
                self._call_for(plugin, "robotstack_register_inputs", registrar.register_input)
                self._call_for(
                    plugin, "robotstack_register_localizers", registrar.register_localizer
                )
            except Exception as exc:  # isolate a plugin whose registration hook raises
                message = f"plugin {plugin_name!r}: {_describe(exc)}"
                self.registration_errors.append(message)
                if info is not None:
                    info.error = message
                continue
            inputs.update(registrar.inputs)
            localizers.update(registrar.localizers)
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

    def _call_for(self, plugin: object, hook_name: str, register: object) -> None:
        """Call ``hook_name(register=...)`` for ``plugin``'s implementation alone, if it has one,
        through pluggy's hook caller: the other plugins' implementations are left out, their
        wrappers kept (they wrap each plugin's call)."""
        implementers = [
            impl.plugin
            for impl in getattr(self._pm.hook, hook_name).get_hookimpls()
            if not (impl.wrapper or impl.hookwrapper)
        ]
        if not any(other is plugin for other in implementers):
            return
        others = [other for other in implementers if other is not plugin]
        self._pm.subset_hook_caller(hook_name, others)(register=register)


class _Registrar:
    """What one plugin registers in one collection: :meth:`register_input` is the registrar passed
    to its ``robotstack_register_inputs``, :meth:`register_localizer` to its
    ``robotstack_register_localizers``. Names are checked against ``existing_*`` (what the
    plugins before it registered) and its own; the host keeps nothing if the plugin's hooks
    raise."""

    def __init__(
        self,
        existing_localizers: Mapping[str, LocalizerPlugin],
        existing_inputs: Mapping[str, InputType],
        distribution: str | None,
    ) -> None:
        self._existing_localizers = existing_localizers
        self._existing_inputs = existing_inputs
        self._distribution = distribution
        self.localizers: dict[str, LocalizerPlugin] = {}
        self.inputs: dict[str, InputType] = {}

    def register_localizer(
        self,
        name: str,
        factory: LocalizerFactory,
        *,
        kind: LocalizerKind,
        inputs: tuple[str, ...],
        description: str,
    ) -> None:
        """See ``robotstack_register_localizers``."""
        _check_name(name, "localizer")
        if name in self._existing_localizers or name in self.localizers:
            raise PluginError(f"localizer name {name!r} is already registered")
        if not isinstance(kind, LocalizerKind):
            raise PluginError(f"localizer {name!r}: kind must be a LocalizerKind")
        if not callable(factory):
            raise PluginError(f"localizer {name!r}: factory is not callable")
        if not inputs:
            raise PluginError(f"localizer {name!r} declares no inputs")
        self.localizers[name] = LocalizerPlugin(
            name, factory, kind, tuple(inputs), description, self._distribution
        )

    def register_input(
        self,
        name: str,
        *,
        description: str,
        requires: tuple[str, ...],
        factory: InputDeriverFactory,
    ) -> None:
        """See ``robotstack_register_inputs``."""
        _check_name(name, "input")
        if name in self._existing_inputs or name in self.inputs:
            raise PluginError(f"input name {name!r} is already registered")
        if not requires:
            raise PluginError(f"derived input {name!r} must require at least one input")
        self.inputs[name] = InputType(
            name, description, tuple(requires), factory, self._distribution
        )


def _check_name(name: str, what: str) -> None:
    if not isinstance(name, str) or not NAME_PATTERN.match(name):
        raise PluginError(f"{what} name {name!r} must match {NAME_PATTERN.pattern}")


def _describe(exc: BaseException) -> str:
    last = traceback.extract_tb(exc.__traceback__)[-1:] if exc.__traceback__ else []
    where = f" (at {last[0].filename}:{last[0].lineno})" if last else ""
    return f"{type(exc).__name__}: {exc}{where}"
