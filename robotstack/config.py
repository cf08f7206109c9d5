"""Layered TOML configuration: defaults < file < ``ROBOTSTACK_*`` environment < CLI flags.

Files are parsed with :mod:`tomllib`, never executed. Environment overrides name a dotted key with
double underscores: ``ROBOTSTACK_CAN__CHANNEL=vcan0`` sets ``can.channel``; values are parsed as
TOML literals where they can be (``0.5``, ``true``, ``"x"``) and taken as strings otherwise.
Errors name the source and the key. The layers are merged before they are checked, so a bad
value from the environment or a flag is reported under the file's name (``<defaults>`` without a
file) and its dotted key; only a variable that conflicts with another is named itself.
"""

from __future__ import annotations

import copy
import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from robotstack.errors import ConfigError

ENV_PREFIX = "ROBOTSTACK_"
#: Variables with the prefix that are not configuration keys.
ENV_RESERVED = frozenset({"ROBOTSTACK_LOAD_PLUGINS", "ROBOTSTACK_DISABLE_PLUGIN_AUTOLOAD"})


#: The UTF-8 byte-order mark some Windows editors put at the start of a text file.
_UTF8_BOM = b"\xef\xbb\xbf"


def load_toml(path: str | Path) -> dict[str, Any]:
    """Parse one TOML file (UTF-8; a leading byte-order mark is accepted); errors name the
    file (and the line, from tomllib, or the byte offset of text that is not UTF-8)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"cannot read: {exc.strerror}", source=str(path)) from exc
    data = data.removeprefix(_UTF8_BOM)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start}); TOML files "
            "must be UTF-8",
            source=str(path),
        ) from exc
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


def env_overrides(environ: Mapping[str, str]) -> dict[str, Any]:
    """The configuration layer given by ``ROBOTSTACK_*`` variables."""
    layer: dict[str, Any] = {}
    for name, text in environ.items():
        if not name.startswith(ENV_PREFIX) or name in ENV_RESERVED:
            continue
        keys = [k.lower() for k in name[len(ENV_PREFIX) :].split("__") if k]
        if not keys:
            continue
        table = layer
        for key in keys[:-1]:
            table = table.setdefault(key, {})
            if not isinstance(table, dict):
                raise ConfigError("conflicts with another variable", source=name)
        table[keys[-1]] = _parse_env_value(text)
    return layer


class ConfigView:
    """Typed, checked access to one table of a configuration.

    ``source`` names where the data came from (a file path); ``prefix`` is the dotted path of this
    table, so errors read ``robot.toml: can.bitrate: must be an integer``.
    """

    def __init__(self, data: Mapping[str, Any], *, source: str, prefix: str = "") -> None:
        self.data = data
        self.source = source
        self.prefix = prefix

    def _key(self, key: str) -> str:
        return f"{self.prefix}.{key}" if self.prefix else key

    def error(self, key: str, message: str) -> ConfigError:
        """A :class:`ConfigError` naming this view's source and ``key``."""
        return ConfigError(message, source=self.source, field=self._key(key))

    def table(self, key: str, *, required: bool = False) -> ConfigView:
        """A sub-table (empty when absent and not required)."""
        value = self.data.get(key)
        if value is None:
            if required:
                raise self.error(key, "missing table")
            value = {}
        if not isinstance(value, Mapping):
            raise self.error(key, f"must be a table, got {type(value).__name__}")
        return ConfigView(value, source=self.source, prefix=self._key(key))

    def tables(self, key: str) -> list[ConfigView]:
        """An array of tables (``[[key]]``), empty when absent."""
        value = self.data.get(key, [])
        if not isinstance(value, list) or not all(isinstance(v, Mapping) for v in value):
            raise self.error(key, "must be an array of tables")
        return [
            ConfigView(v, source=self.source, prefix=f"{self._key(key)}[{i}]")
            for i, v in enumerate(value)
        ]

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
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, f"must be an integer, got {value!r}")
        if min is not None and value < min:
            raise self.error(key, f"must be >= {min}, got {value}")
        if max is not None and value > max:
            raise self.error(key, f"must be <= {max}, got {value}")
        return value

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
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(key, f"must be a number, got {value!r}")
        number = float(value)
        if not math.isfinite(number):
            raise self.error(key, f"must be finite, got {value!r}")
        if positive and number <= 0:
            raise self.error(key, f"must be > 0, got {value}")
        if min is not None and number < min:
            raise self.error(key, f"must be >= {min}, got {value}")
        if max is not None and number > max:
            raise self.error(key, f"must be <= {max}, got {value}")
        return number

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
) -> ConfigView:
    """Merge the four layers and return a view of the result, sourced to the file when given."""
    data = dict(defaults)
    source = "<defaults>"
    if path is not None:
        data = merge(data, load_toml(path))
        source = str(path)
    data = merge(data, env_overrides(environ))
    if flags:
        data = merge(data, flags)
    return ConfigView(data, source=source)
