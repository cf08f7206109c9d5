"""The recording flags shared by commands that record a run: ``--record FILE.mcap`` and the live
Foxglove view (``--foxglove``, ``--foxglove-host`` (127.0.0.1 unless told otherwise),
``--foxglove-port``); see docs/recording.md."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import click
from rich.console import Console

if TYPE_CHECKING:  # the recorder imports the Foxglove SDK and OpenCV: only when recording
    from robotstack.runtime.recorder import McapRecorder

F = TypeVar("F", bound=Callable[..., Any])


def recording_options(what: str) -> Callable[[F], F]:
    """Add ``--record``, ``--foxglove``, ``--foxglove-host`` and ``--foxglove-port``;
    ``what`` says in ``--record``'s help which channels the command writes."""

    def decorate(func: F) -> F:
        options = [
            click.option(
                "--record",
                type=click.Path(dir_okay=False, path_type=Path),
                default=None,
                help=f"Write MCAP: {what}.",
            ),
            click.option(
                "--foxglove", is_flag=True, help="Serve the live Foxglove WebSocket view."
            ),
            click.option("--foxglove-host", default="127.0.0.1", show_default=True),
            click.option("--foxglove-port", default=8765, show_default=True, type=int),
        ]
        for option in reversed(options):
            func = option(func)
        return func

    return decorate


def open_recorder(
    record: Path | None, *, foxglove: bool, host: str, port: int, console: Console | None = None
) -> McapRecorder | None:
    """The MCAP file and/or live server the flags ask for (``None`` when neither); says where
    the live view is on ``console``."""
    if record is None and not foxglove:
        return None
    from robotstack.runtime.recorder import McapRecorder

    recorder = McapRecorder(record, live=foxglove, host=host, port=port)
    if foxglove and console is not None:
        console.print(f"Foxglove live view on ws://{host}:{port}")
    return recorder
