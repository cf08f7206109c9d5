"""Output files that never destroy what the user has.

The rule every command that writes files follows: an existing output is refused unless the
caller forces it; every output is checked before the work starts (after the inputs were read);
the content is written under a temporary name in the same folder and renamed onto the target
only when all of a run's outputs were written, so a failed run leaves nothing new and the old
files as they were. Folders an output needs may be created (``create_parents``); they are
created only when writing starts and removed again when the run fails.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path

from robotstack.errors import ConfigError


class OutputError(ConfigError):
    """An output file that cannot be written; ``path`` is the output as the caller named it."""

    def __init__(self, message: str, *, path: Path) -> None:
        self.path = path
        self.reason = message
        super().__init__(message, source=str(path))


def check_output(path: Path, *, force: bool, create_parents: bool = False) -> None:
    """Raise :class:`OutputError` naming ``path`` when it cannot be written as an output: it
    exists (and ``force`` is false) or is a folder, or its folder is missing (unless
    ``create_parents`` and it can be created under a writable folder) or not writable."""
    if path.is_dir():
        raise OutputError("is a directory, not a file", path=path)
    if path.exists() and not force:
        raise OutputError("exists; pass --force to replace it", path=path)
    parent = path.parent
    if create_parents:
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
    if not parent.is_dir():
        what = "is not a folder" if parent.exists() else "does not exist"
        raise OutputError(f"cannot write here: {parent} {what}", path=path)
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"cannot write here: {parent} is not writable", path=path)


def check_outputs(paths: Sequence[Path], *, force: bool, create_parents: bool = False) -> None:
    """:func:`check_output` for each of a run's outputs, and refuse two that name one file."""
    seen: dict[Path, Path] = {}
    for path in paths:
        resolved = path.resolve()
        if resolved in seen:
            raise OutputError(f"is also given as the output {seen[resolved]}", path=path)
        seen[resolved] = path
        check_output(path, force=force, create_parents=create_parents)


def _create_parents(paths: Sequence[Path]) -> list[Path]:
    """Create the missing folders of ``paths``; returns the ones created, deepest first."""
    created: list[Path] = []
    for path in paths:
        missing = [p for p in path.parents if not p.exists()]
        for folder in reversed(missing):
            folder.mkdir()
            created.append(folder)
    return created[::-1]


@contextlib.contextmanager
def atomic_outputs(
    paths: Sequence[Path], *, force: bool, create_parents: bool = False
) -> Iterator[list[Path]]:
    """Check ``paths`` (:func:`check_outputs`), yield one temporary path beside each (same
    suffix, so writers that go by it work), and rename them all onto ``paths`` when the block
    ends without an exception; on an exception the temporary files and the folders created
    for them are removed and ``paths`` are untouched."""
    check_outputs(paths, force=force, create_parents=create_parents)
    created = _create_parents(paths) if create_parents else []
    temporaries: list[Path] = []
    try:
        for path in paths:
            fd, name = tempfile.mkstemp(
                dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix
            )
            os.close(fd)
            temporaries.append(Path(name))
        yield temporaries
    except BaseException:
        for temporary in temporaries:
            temporary.unlink(missing_ok=True)
        for folder in created:
            with contextlib.suppress(OSError):  # not empty: something else wrote there
                folder.rmdir()
        raise
    for temporary, path in zip(temporaries, paths, strict=True):
        os.replace(temporary, path)


@contextlib.contextmanager
def atomic_output(path: Path, *, force: bool, create_parents: bool = False) -> Iterator[Path]:
    """:func:`atomic_outputs` for one file."""
    with atomic_outputs([path], force=force, create_parents=create_parents) as (temporary,):
        yield temporary


Writer = Callable[[Path], None]
"""Writes one output's content to the path it is given (a temporary name)."""


def write_outputs(
    writers: Mapping[Path, Writer], *, force: bool, create_parents: bool = False
) -> None:
    """Write each output (target → its writer) under a temporary name and rename them all into
    place when every writer succeeded (:func:`atomic_outputs`); an :class:`OSError` becomes an
    :class:`OutputError` naming the output being written."""
    paths = list(writers)
    with atomic_outputs(paths, force=force, create_parents=create_parents) as temporaries:
        for path, temporary in zip(paths, temporaries, strict=True):
            try:
                writers[path](temporary)
            except OSError as error:
                raise OutputError(f"cannot write: {error.strerror or error}", path=path) from None
