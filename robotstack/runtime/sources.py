"""Stereo source specs: ``SCHEME:TARGET?key=value&...`` selects a :class:`StereoSource`.

Examples: ``zed2:/dev/video0?mode=HD720&fps=30``, ``video:run.mkv?calib=SN123.conf``,
``kitti:DIR``, ``sim:office?condition=2&route=loop``, ``dataset:DIR``.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from urllib.parse import parse_qsl

from robotstack.clock import Clock
from robotstack.drivers.zed2.frames import StereoSource
from robotstack.errors import InputError

#: scheme -> "module:function"; the function takes (SourceSpec, clock=Clock) -> StereoSource.
OPENERS: dict[str, str] = {
    "zed2": "robotstack.drivers.zed2.sources:open_zed2",
    "video": "robotstack.drivers.zed2.sources:open_video",
    "kitti": "robotstack.drivers.zed2.sources:open_kitti",
    "sim": "robotstack.sim.source:open_sim",
    "dataset": "robotstack.sim.dataset:open_dataset",
}


@dataclass(frozen=True)
class SourceSpec:
    """A parsed source spec: ``scheme``, ``target`` (path, device or world) and ``params``."""

    scheme: str
    target: str
    params: dict[str, str] = field(default_factory=dict)
    text: str = ""

    def error(self, message: str, key: str | None = None) -> InputError:
        """An :class:`InputError` naming this spec (and the parameter)."""
        return InputError(message, source=f"source {self.text!r}", field=key)

    def take(self, key: str, default: str | None = None) -> str | None:
        """A parameter's text, or ``default``."""
        return self.params.get(key, default)

    def check_known(self, known: set[str]) -> None:
        """Reject parameters the source does not know."""
        unknown = sorted(set(self.params) - known)
        if unknown:
            raise self.error(f"unknown parameter (known: {', '.join(sorted(known))})", unknown[0])


def parse_source_spec(text: str) -> SourceSpec:
    """Parse ``SCHEME:TARGET?query``; raise :class:`InputError` on an unknown scheme."""
    scheme, sep, rest = text.partition(":")
    if not sep or scheme not in OPENERS:
        raise InputError(
            f"unknown source scheme {scheme!r} (known: {', '.join(sorted(OPENERS))})",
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
    module_name, function_name = OPENERS[spec.scheme].split(":")
    opener: Callable[..., StereoSource] = getattr(
        importlib.import_module(module_name), function_name
    )
    return opener(spec, clock=clock)
