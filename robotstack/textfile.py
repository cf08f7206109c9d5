"""Reading a text input file (UTF-8) with errors that name the file."""

from __future__ import annotations

from pathlib import Path

from robotstack.errors import InputError


def read_text(path: Path, what: str | None = None) -> str:
    """The UTF-8 text of ``path``. :class:`InputError` naming the file when it cannot be read
    or is not UTF-8; ``what`` (e.g. ``"trajectory"``) names the kind of file in the message."""
    try:
        return path.read_text(encoding="utf-8")
    except OSError as exc:
        reading = f"cannot read {what}" if what else "cannot read"
        raise InputError(f"{reading}: {exc.strerror}", source=str(path)) from exc
    except UnicodeDecodeError as exc:
        message = f"{what} is not UTF-8 text" if what else "not UTF-8 text"
        raise InputError(message, source=str(path)) from exc
