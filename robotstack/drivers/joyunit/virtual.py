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


def virtual_bus_pair(channel: str | None = None) -> tuple[can.BusABC, can.BusABC]:
    """Two connected ``virtual`` buses (host side, unit side) on a fresh channel. They keep the
    sender's stamps, so a simulator stepped by a manual clock stamps frames in that clock."""
    name = channel or unique_channel()
    host, unit = (
        open_bus(
            interface="virtual",
            channel=name,
            ignore_config=True,
            receive_own_messages=False,
            preserve_timestamps=True,
        )
        for _ in range(2)
    )
    return host, unit
