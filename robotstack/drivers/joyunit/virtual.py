"""In-process buses for tests, the simulated demo and the runtime's simulation mode."""

from __future__ import annotations

import itertools
import os

import can

from robotstack.drivers.joyunit.bus import open_bus

_channels = itertools.count()


def unique_channel(prefix: str = "joyunit") -> str:
    """A ``virtual`` channel name no other bus in this process uses."""
    return f"{prefix}-{os.getpid()}-{next(_channels)}"


def open_virtual_bus(channel: str, *, preserve_timestamps: bool = True) -> can.BusABC:
    """A python-can ``virtual`` bus on ``channel`` that ignores python-can's user config files
    and never hears its own frames. ``preserve_timestamps``: a received frame keeps the
    sender's stamp (a simulator stepped by a manual clock stamps in that clock); else it is
    stamped with the wall clock on receipt, as SocketCAN's kernel does."""
    return open_bus(
        interface="virtual",
        channel=channel,
        ignore_config=True,
        receive_own_messages=False,
        preserve_timestamps=preserve_timestamps,
    )


def virtual_bus_pair(channel: str | None = None) -> tuple[can.BusABC, can.BusABC]:
    """Two connected ``virtual`` buses (host side, unit side) on a fresh channel. They keep the
    sender's stamps, so a simulator stepped by a manual clock stamps frames in that clock."""
    name = channel or unique_channel()
    return open_virtual_bus(name), open_virtual_bus(name)
