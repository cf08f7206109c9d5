"""Reading a text input file (UTF-8) with errors that name the file: the one decoding rule of
every text loader (TUM, KITTI calibration, ZED ``.conf``, routes, TOML, and the CSV files:
video stamp sidecars, dataset frame lists)."""

from __future__ import annotations

import csv
import io
from pathlib import Path

from robotstack.errors import InputError

#: The UTF-8 byte-order mark some Windows editors put at the start of a text file.
UTF8_BOM = b"\xef\xbb\xbf"


def read_text(path: Path, what: str | None = None, *, error: type[InputError] = InputError) -> str:
    """The UTF-8 text of ``path`` (a leading byte-order mark is dropped). ``error`` (an
    :class:`InputError` class, :class:`InputError` itself by default) naming the file when it
    cannot be read or is not UTF-8 (with the first bad byte and its offset); ``what`` (e.g.
    ``"trajectory"``) names the kind of file in the message."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        reading = f"cannot read {what}" if what else "cannot read"
        raise error(f"{reading}: {exc.strerror}", source=str(path)) from exc
    data = data.removeprefix(UTF8_BOM)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        kind = f"{what} is not UTF-8 text" if what else "not UTF-8 text"
        raise error(
            f"{kind} (byte 0x{data[exc.start]:02x} at offset {exc.start})", source=str(path)
        ) from exc


def read_csv_rows(path: Path, what: str | None = None) -> list[tuple[int, list[str]]]:
    """The rows of a CSV text file (read as :func:`read_text` reads it), each with the number of
    the line it ends on (1-based); text the csv module rejects (a stray carriage return, an
    unclosed quote) is an :class:`InputError` naming the file and the line."""
    reader = csv.reader(io.StringIO(read_text(path, what), newline=""))
    rows: list[tuple[int, list[str]]] = []
    while True:
        try:
            row = next(reader)
        except StopIteration:
            return rows
        except csv.Error as exc:
            raise InputError(f"not CSV: {exc}", source=f"{path}:{reader.line_num}") from exc
        rows.append((reader.line_num, row))
