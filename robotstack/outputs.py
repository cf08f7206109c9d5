"""Output files that never destroy what the user has: an existing file is refused unless the
caller forces it, and the content is written under a temporary name in the same folder and
renamed onto the target only when writing succeeded.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from robotstack.errors import ConfigError


def check_output(path: Path, *, force: bool) -> None:
    """Raise :class:`ConfigError` naming ``path`` when it cannot be written as an output: it
    exists (and ``force`` is false) or is a folder, or its folder is missing or not writable."""
    if path.is_dir():
        raise ConfigError("is a folder, not a file", source=str(path))
    if path.exists() and not force:
        raise ConfigError("exists; pass --force to replace it", source=str(path))
    parent = path.parent
    if not parent.is_dir():
        what = "is not a folder" if parent.exists() else "does not exist"
        raise ConfigError(f"cannot write here: {parent} {what}", source=str(path))
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(f"cannot write here: {parent} is not writable", source=str(path))


@contextlib.contextmanager
def atomic_output(path: Path, *, force: bool) -> Iterator[Path]:
    """Check ``path`` (:func:`check_output`), yield a temporary path beside it with the same
    suffix, and rename it onto ``path`` when the block ends without an exception; on an exception
    the temporary file is removed and ``path`` is untouched."""
    check_output(path, force=force)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)
    os.close(fd)
    temporary = Path(name)
    try:
        yield temporary
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise
    os.replace(temporary, path)
