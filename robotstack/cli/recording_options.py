"""The recording flags shared by commands that record a run: ``--record FILE.mcap`` and the live
Foxglove view (``--foxglove``, ``--foxglove-host`` (127.0.0.1 unless told otherwise),
``--foxglove-port``); see docs/recording.md."""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import click
from rich.console import Console

from robotstack.cli.outputs import check_outputs
from robotstack.clock import Clock, WallClock
from robotstack.outputs import atomic_output

if TYPE_CHECKING:  # the recorder imports the Foxglove SDK and OpenCV: only when recording
    from robotstack.runtime.recorder import McapRecorder, Recorder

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
    record: Path | None,
    *,
    clock: Clock,
    foxglove: bool,
    host: str,
    port: int,
    console: Console | None = None,
) -> McapRecorder | None:
    """The MCAP file and/or live server the flags ask for (``None`` when neither), its records
    stamped on ``clock`` and dated by the system's wall clock now; says where the live view is
    on ``console``."""
    if record is None and not foxglove:
        return None
    from robotstack.runtime.live_view import forward_sdk_log
    from robotstack.runtime.recorder import McapRecorder

    if foxglove:
        forward_sdk_log(logging.WARNING)
    recorder = McapRecorder(
        record, clock=clock, wall_clock=WallClock(), live=foxglove, host=host, port=port
    )
    if foxglove and console is not None:
        console.print(f"Foxglove live view on ws://{host}:{port}")
    return recorder


@dataclass
class StagedRecording:
    """The recorder of one run, opened by :meth:`start` once the run is ready (see
    :func:`staged_recording`)."""

    record: Path | None
    temporary: Path | None
    foxglove: bool
    host: str
    port: int
    recorder: McapRecorder | None = None

    @property
    def wanted(self) -> bool:
        """Whether the flags ask for a recording (a file, a live view or both)."""
        return self.record is not None or self.foxglove

    def start(self, clock: Clock, console: Console | None = None) -> Recorder:
        """Open the MCAP file (under its temporary name) and/or the live view, for records
        stamped on ``clock``; a recorder that drops everything when neither was asked for."""
        from robotstack.runtime.recorder import NullRecorder

        self.recorder = open_recorder(
            self.temporary,
            clock=clock,
            foxglove=self.foxglove,
            host=self.host,
            port=self.port,
            console=console,
        )
        return self.recorder if self.recorder is not None else NullRecorder()


def incomplete_path(record: Path) -> Path:
    """Where the recording of a run that failed after it started goes: ``NAME.incomplete.mcap``
    beside ``--record``, so the user's file is never replaced by a partial one."""
    return record.with_name(f"{record.stem}.incomplete{record.suffix}")


@contextlib.contextmanager
def staged_recording(
    record: Path | None, *, foxglove: bool, host: str, port: int, force: bool
) -> Iterator[StagedRecording]:
    """``--record`` under the output rule: refused when it exists unless ``force`` (a usage
    error naming ``--record``), written under a temporary name beside it and renamed onto it
    when the block ends without an exception. A run that fails before
    :meth:`StagedRecording.start` leaves nothing; one that fails after it keeps what was
    recorded as :func:`incomplete_path` (unless that name is taken)."""
    check_outputs({"--record": record}, force=force)
    if record is None:
        staged = StagedRecording(None, None, foxglove, host, port)
        try:
            yield staged
        finally:
            if staged.recorder is not None:
                staged.recorder.close()
        return
    with atomic_output(record, force=force, create_parents=True) as temporary:
        staged = StagedRecording(record, temporary, foxglove, host, port)
        try:
            yield staged
        except BaseException:
            if staged.recorder is not None:
                staged.recorder.close()
                incomplete = incomplete_path(record)
                if not incomplete.exists():
                    os.replace(temporary, incomplete)
            raise
        if staged.recorder is not None:
            staged.recorder.close()
