"""Stereo source specs: ``SCHEME:TARGET?key=value&...`` selects a :class:`StereoSource`.

Examples: ``zed2:/dev/video0?mode=HD720&fps=30``, ``video:run.mkv?calib=SN123.conf``,
``kitti:DIR``, ``sim:office?condition=2&route=loop``, ``dataset:DIR``.

:data:`SOURCES` is the registry: each scheme's opener (imported only when a spec of that scheme
is opened, so this module imports no room) and its facts. A spec's parameters are read through
:class:`SourceSpec`'s typed getters, whose errors name the spec and the parameter.
"""

from __future__ import annotations

import enum
import importlib
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from urllib.parse import parse_qsl

from robotstack.clock import Clock
from robotstack.errors import InputError
from robotstack.ranges import Range
from robotstack.stereo import StereoSource


class SourceTarget(enum.Enum):
    """What a spec's ``TARGET`` names: a device node, a file or folder, or a simulated world."""

    DEVICE = "device"
    PATH = "path"
    WORLD = "world"


@dataclass(frozen=True)
class SourceKind:
    """One scheme of the registry.

    - ``opener``: ``"module:function"``; the function takes ``(SourceSpec, *, clock: Clock)``
      and returns a :class:`StereoSource`.
    - ``replay``: the frames were recorded before (a file or folder is replayed and ends); a live
      or simulated source produces them as it goes.
    - ``target``: what ``TARGET`` names; a :attr:`SourceTarget.PATH` is resolved against the
      folder of the configuration that names it.
    """

    opener: str
    replay: bool
    target: SourceTarget


SOURCES: Mapping[str, SourceKind] = {
    "zed2": SourceKind("robotstack.drivers.zed2.sources:open_zed2", False, SourceTarget.DEVICE),
    "video": SourceKind("robotstack.runtime.video_source:open_video", True, SourceTarget.PATH),
    "kitti": SourceKind("robotstack.datasets.kitti:open_kitti", True, SourceTarget.PATH),
    "sim": SourceKind("robotstack.sim.source:open_sim", False, SourceTarget.WORLD),
    "dataset": SourceKind("robotstack.sim.dataset:open_dataset", True, SourceTarget.PATH),
}

_INTEGER = re.compile(r"[+-]?[0-9]+")
_TRUE = {"1", "true", "yes", "on"}
_FALSE = {"0", "false", "no", "off", ""}


@dataclass(frozen=True)
class SourceSpec:
    """A parsed source spec: ``scheme``, ``target`` (path, device or world) and ``params``.

    The getters read one parameter each: a missing parameter gives ``default``; a present one must
    parse, or the :class:`InputError` names the spec and the parameter.
    """

    scheme: str
    target: str
    params: dict[str, str] = field(default_factory=dict)
    text: str = ""

    @property
    def kind(self) -> SourceKind:
        """The registry entry of this spec's scheme."""
        return SOURCES[self.scheme]

    def error(self, message: str, key: str | None = None) -> InputError:
        """An :class:`InputError` naming this spec (and the parameter)."""
        return InputError(message, source=f"source {self.text!r}", field=key)

    def take(self, key: str, default: str | None = None) -> str | None:
        """A parameter's text, or ``default``."""
        return self.params.get(key, default)

    def get_str(self, key: str, default: str) -> str:
        """A parameter's text; ``default`` when absent or empty."""
        return self.params.get(key) or default

    def get_flag(self, key: str, default: bool = False) -> bool:
        """A boolean: ``1/true/yes/on`` or ``0/false/no/off`` (empty is false)."""
        text = self.params.get(key)
        if text is None:
            return default
        if text.lower() in _TRUE:
            return True
        if text.lower() in _FALSE:
            return False
        raise self.error(f"expected 0/1, got {text!r}", key)

    def get_float(
        self,
        key: str,
        default: float,
        *,
        min: float | None = None,
        max: float | None = None,
        positive: bool = False,
    ) -> float:
        """A finite number within [min, max] (and > 0 when ``positive``)."""
        text = self.params.get(key)
        if text is None:
            return default
        try:
            value = float(text)
        except ValueError:
            raise self.error(f"not a number: {text!r}", key) from None
        self._check(key, value, Range.bounds(min=min, max=max, positive=positive))
        return value

    def get_int(
        self,
        key: str,
        default: int,
        *,
        min: int | None = None,
        max: int | None = None,
    ) -> int:
        """An integer (decimal digits, optionally signed) within [min, max]."""
        text = self.params.get(key)
        if text is None:
            return default
        if not _INTEGER.fullmatch(text):
            raise self.error(f"not an integer: {text!r}", key)
        value = int(text)
        self._check(key, value, Range(min, max, integer=True))
        return value

    def _check(self, key: str, value: float, allowed: Range) -> None:
        problem = allowed.problem(value)
        if problem is not None:
            raise self.error(problem, key)

    def check_known(self, known: set[str]) -> None:
        """Reject parameters the source does not know."""
        unknown = sorted(set(self.params) - known)
        if unknown:
            raise self.error(f"unknown parameter (known: {', '.join(sorted(known))})", unknown[0])


def parse_source_spec(text: str) -> SourceSpec:
    """Parse ``SCHEME:TARGET?query``; raise :class:`InputError` on an unknown scheme."""
    scheme, sep, rest = text.partition(":")
    if not sep or scheme not in SOURCES:
        raise InputError(
            f"unknown source scheme {scheme!r} (known: {', '.join(sorted(SOURCES))})",
            source=f"source {text!r}",
        )
    target, _, query = rest.partition("?")
    try:
        params = dict(parse_qsl(query, keep_blank_values=True, strict_parsing=bool(query)))
    except ValueError as exc:
        raise InputError(f"bad query string: {exc}", source=f"source {text!r}") from exc
    return SourceSpec(scheme, target, params, text)


def open_source(text: str, *, clock: Clock) -> StereoSource:
    """Open the stereo source a spec names."""
    spec = parse_source_spec(text)
    module_name, function_name = spec.kind.opener.split(":")
    opener: Callable[..., StereoSource] = getattr(
        importlib.import_module(module_name), function_name
    )
    return opener(spec, clock=clock)
