"""Layered TOML configuration: defaults < file < ``ROBOTSTACK_*`` environment < CLI flags.

Files are parsed with :mod:`tomllib`, never executed. Environment overrides name a dotted key with
double underscores: ``ROBOTSTACK_CAN__CHANNEL=vcan0`` sets ``can.channel``; values are parsed as
TOML literals where they can be (``0.5``, ``true``, ``"x"``) and taken as strings otherwise.
Errors name the source and the key: the layers are merged before they are checked, but the
merged view remembers which variable or flag set each key, so a bad value from the environment
is reported under the variable's name (``ROBOTSTACK_CAN__BITRATE: can.bitrate: ...``), one from
a flag under ``--set``, and every other under the file's name (``<defaults>`` without a file).
"""

from __future__ import annotations

import copy
import re
import tomllib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TypeVar

from robotstack.errors import ConfigError, InputError
from robotstack.ranges import Range
from robotstack.textfile import read_text

T = TypeVar("T")

ENV_PREFIX = "ROBOTSTACK_"
#: Variables with the prefix that are not configuration keys.
ENV_RESERVED = frozenset({"ROBOTSTACK_LOAD_PLUGINS", "ROBOTSTACK_DISABLE_PLUGIN_AUTOLOAD"})


def load_toml(path: str | Path) -> dict[str, Any]:
    """Parse one TOML file (UTF-8 as :func:`~robotstack.textfile.read_text` reads it: a leading
    byte-order mark is accepted); errors name the file (and the line, from tomllib, or the byte
    offset of text that is not UTF-8)."""
    path = Path(path)
    text = read_text(path, error=ConfigError)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"not valid TOML: {exc}", source=str(path)) from exc


def merge(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """Deep merge: tables merge key by key, everything else (arrays too) is replaced."""
    result = copy.deepcopy(dict(base))
    for key, value in override.items():
        if isinstance(value, Mapping) and isinstance(result.get(key), Mapping):
            result[key] = merge(result[key], value)
        else:
            result[key] = copy.deepcopy(value)
    return result


def _parse_env_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _env_keys(environ: Mapping[str, str]) -> dict[str, list[str]]:
    """Each ``ROBOTSTACK_*`` configuration variable's key path (lower case)."""
    paths: dict[str, list[str]] = {}
    for name in environ:
        if not name.startswith(ENV_PREFIX) or name in ENV_RESERVED:
            continue
        keys = [k.lower() for k in name[len(ENV_PREFIX) :].split("__") if k]
        if keys:
            paths[name] = keys
    return paths


def env_overrides(environ: Mapping[str, str]) -> dict[str, Any]:
    """The configuration layer given by ``ROBOTSTACK_*`` variables."""
    layer: dict[str, Any] = {}
    for name, keys in _env_keys(environ).items():
        table = layer
        for key in keys[:-1]:
            table = table.setdefault(key, {})
            if not isinstance(table, dict):
                raise ConfigError("conflicts with another variable", source=name)
        table[keys[-1]] = _parse_env_value(environ[name])
    return layer


def _leaf_keys(layer: Mapping[str, Any], prefix: str = "") -> list[str]:
    """The dotted keys of the values (not tables) in ``layer``."""
    keys: list[str] = []
    for key, value in layer.items():
        dotted = f"{prefix}.{key}" if prefix else key
        keys += _leaf_keys(value, dotted) if isinstance(value, Mapping) else [dotted]
    return keys


def _set_origin(origins: dict[str, str], dotted: str, origin: str) -> None:
    """Record that ``origin`` set ``dotted``, replacing whatever set the keys under it."""
    for key in [k for k in origins if k.startswith(dotted + ".")]:
        del origins[key]
    origins[dotted] = origin


class ConfigView:
    """Typed, checked access to one table of a configuration.

    ``source`` names where the data came from (a file path); ``prefix`` is the dotted path of this
    table, so errors read ``robot.toml: can.bitrate: must be an integer``. ``origins`` maps the
    dotted keys that another layer set (an environment variable, a flag) to its name; errors about
    those keys, or keys under them, name it instead of ``source``.
    """

    def __init__(
        self,
        data: Mapping[str, Any],
        *,
        source: str,
        prefix: str = "",
        origins: Mapping[str, str] | None = None,
    ) -> None:
        self.data = data
        self.source = source
        self.prefix = prefix
        self.origins: Mapping[str, str] = origins or {}

    def _key(self, key: str) -> str:
        return f"{self.prefix}.{key}" if self.prefix else key

    def origin(self, key: str | None = None) -> str:
        """What set ``key`` of this table (this table itself when ``None``): the variable or
        flag that set it or a table above it, else :attr:`source`."""
        parts = re.sub(r"\[\d+\]", "", self._key(key) if key else self.prefix).split(".")
        for end in range(len(parts), 0, -1):
            found = self.origins.get(".".join(parts[:end]))
            if found is not None:
                return found
        return self.source

    def error(self, key: str, message: str) -> ConfigError:
        """A :class:`ConfigError` naming what set ``key`` (see :meth:`origin`) and the key."""
        return ConfigError(message, source=self.origin(key), field=self._key(key))

    def build(self, factory: Callable[..., T], /, **values: Any) -> T:
        """``factory(**values)`` (a parameter dataclass that checks itself); an
        :class:`InputError` it raises without a source is re-homed here: onto the field's key of
        this table and what set it, or onto the table when it names no field."""
        try:
            return factory(**values)
        except InputError as exc:
            if exc.source is not None:
                raise
            if exc.field:
                raise self.error(exc.field, exc.message) from exc
            raise ConfigError(exc.message, source=self.origin(), field=self.prefix or None) from exc

    def renamed(self, renames: Mapping[str, str], warnings: list[str]) -> ConfigView:
        """This table with each deprecated key of ``renames`` (old -> new spelling) read as its
        new spelling: a warning naming what set it and the key goes to ``warnings``, and errors
        about the value still name what set it. Both spellings at once is an error."""
        data = dict(self.data)
        origins = dict(self.origins)
        for old, new in renames.items():
            if old not in data:
                continue
            if new in data:
                raise self.error(old, f"deprecated spelling of {self._key(new)}, which is set too")
            warnings.append(
                f"{self.origin(old)}: {self._key(old)}: deprecated spelling, read as "
                f"{self._key(new)} (rename it; the old spelling will stop being read)"
            )
            data[new] = data.pop(old)
            if self._key(old) in origins:
                origins[self._key(new)] = origins.pop(self._key(old))
        return ConfigView(data, source=self.source, prefix=self.prefix, origins=origins)

    def _view(self, data: Mapping[str, Any], prefix: str) -> ConfigView:
        return ConfigView(data, source=self.source, prefix=prefix, origins=self.origins)

    def table(self, key: str, *, required: bool = False) -> ConfigView:
        """A sub-table (empty when absent and not required)."""
        value = self.data.get(key)
        if value is None:
            if required:
                raise self.error(key, "missing table")
            value = {}
        if not isinstance(value, Mapping):
            raise self.error(key, f"must be a table, got {type(value).__name__}")
        return self._view(value, self._key(key))

    def tables(self, key: str) -> list[ConfigView]:
        """An array of tables (``[[key]]``), empty when absent."""
        value = self.data.get(key, [])
        if not isinstance(value, list) or not all(isinstance(v, Mapping) for v in value):
            raise self.error(key, "must be an array of tables")
        return [self._view(v, f"{self._key(key)}[{i}]") for i, v in enumerate(value)]

    def get_str(self, key: str, default: str | None = None) -> str:
        """A string value; ``default`` when absent (missing and no default is an error)."""
        value = self.data.get(key, default)
        if value is None:
            raise self.error(key, "missing")
        if not isinstance(value, str):
            raise self.error(key, f"must be a string, got {type(value).__name__}")
        return value

    def get_bool(self, key: str, default: bool | None = None) -> bool:
        """A boolean value."""
        value = self.data.get(key, default)
        if value is None:
            raise self.error(key, "missing")
        if not isinstance(value, bool):
            raise self.error(key, f"must be true or false, got {value!r}")
        return value

    def get_int(
        self,
        key: str,
        default: int | None = None,
        *,
        min: int | None = None,
        max: int | None = None,
    ) -> int:
        """An integer value within [min, max]."""
        value = self.data.get(key, default)
        if value is None:
            raise self.error(key, "missing")
        self._check(key, value, Range(min, max, integer=True))
        return int(value)

    def get_float(
        self,
        key: str,
        default: float | None = None,
        *,
        min: float | None = None,
        max: float | None = None,
        positive: bool = False,
    ) -> float:
        """A finite number within [min, max] (and > 0 when ``positive``)."""
        value = self.data.get(key, default)
        if value is None:
            raise self.error(key, "missing")
        self._check(key, value, Range.bounds(min=min, max=max, positive=positive))
        return float(value)

    def _check(self, key: str, value: object, allowed: Range) -> None:
        problem = allowed.problem(value)
        if problem is not None:
            raise self.error(key, problem)

    def check_known(self, known: set[str] | frozenset[str]) -> None:
        """Reject keys this table does not know (a typo must not silently fall back)."""
        unknown = sorted(set(self.data) - set(known))
        if unknown:
            raise self.error(unknown[0], f"unknown key (known: {', '.join(sorted(known))})")


def load_layered(
    *,
    defaults: Mapping[str, Any],
    path: str | Path | None,
    environ: Mapping[str, str],
    flags: Mapping[str, Any] | None = None,
    flag_names: Mapping[str, str] | None = None,
) -> ConfigView:
    """Merge the four layers and return a view of the result, sourced to the file when given
    and to the variable or flag for the keys they set: ``flag_names`` maps a dotted key to the
    command's own flag for it, ``--set`` otherwise."""
    data = dict(defaults)
    source = "<defaults>"
    if path is not None:
        data = merge(data, load_toml(path))
        source = str(path)
    data = merge(data, env_overrides(environ))
    origins: dict[str, str] = {}
    for name, keys in _env_keys(environ).items():
        _set_origin(origins, ".".join(keys), name)
    if flags:
        data = merge(data, flags)
        for dotted in _leaf_keys(flags):
            _set_origin(origins, dotted, (flag_names or {}).get(dotted, "--set"))
    return ConfigView(data, source=source, origins=origins)
