"""Output options of a command: the rule of :mod:`robotstack.outputs` (refused when they exist
unless ``--force``, checked before the work starts, written under temporary names and renamed
into place when the run succeeded), with its errors turned into usage errors naming the option
(``click.BadParameter``: exit status 2). Folders an output needs are created when writing
starts, so a refused or failed command leaves no empty folders behind.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Mapping
from pathlib import Path

import click

from robotstack import outputs as core


@contextlib.contextmanager
def _named(given: list[tuple[str, Path]]) -> Iterator[None]:
    try:
        yield
    except core.OutputError as error:
        option = next(name for name, path in given if path is error.path)
        raise click.BadParameter(f"{error.path} {error.reason}", param_hint=option) from None


def _given(outputs: Mapping[str, Path | None]) -> list[tuple[str, Path]]:
    return [(option, path) for option, path in outputs.items() if path is not None]


def check_outputs(outputs: Mapping[str, Path | None], *, force: bool) -> None:
    """Refuse an output that exists (unless ``force``), is a folder, names the same file as
    another output, or lies in a folder that cannot be created or written. ``outputs``: option
    name → path (``None``: option not given)."""
    given = _given(outputs)
    with _named(given):
        core.check_outputs([path for _, path in given], force=force, create_parents=True)


@contextlib.contextmanager
def atomic_outputs(outputs: Mapping[str, Path | None], *, force: bool) -> Iterator[dict[str, Path]]:
    """:func:`robotstack.outputs.atomic_outputs` for the given options: yields option name →
    the temporary path to write (options that were not given are left out)."""
    check_outputs(outputs, force=force)  # the same check as below, naming the option
    given = _given(outputs)
    paths = [path for _, path in given]
    with core.atomic_outputs(paths, force=force, create_parents=True) as temporaries:
        yield {option: temp for (option, _), temp in zip(given, temporaries, strict=True)}
