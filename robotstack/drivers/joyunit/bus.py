"""Opening python-can buses for a profile, and describing CAN error frames."""

from __future__ import annotations

from typing import Any

import can
from can.typechecking import CanFilter

from robotstack.errors import ConfigError

DEFAULT_INTERFACE = "socketcan"
DEFAULT_CHANNEL = "can0"

#: SocketCAN error classes (linux/can/error.h), bit in the error frame's ID → meaning.
ERROR_CLASSES: dict[int, str] = {
    0x001: "TX timeout",
    0x002: "lost arbitration",
    0x004: "controller problem",
    0x008: "protocol violation",
    0x010: "transceiver status",
    0x020: "no ACK on transmission",
    0x040: "bus-off",
    0x080: "bus error",
    0x100: "controller restarted",
}


def describe_error_frame(msg: can.Message) -> str:
    """A readable description of an error frame's classes (e.g. ``bus-off, bus error``)."""
    classes = [text for bit, text in ERROR_CLASSES.items() if msg.arbitration_id & bit]
    return ", ".join(classes) or f"error frame 0x{msg.arbitration_id:x}"


def open_bus(
    *,
    interface: str = DEFAULT_INTERFACE,
    channel: str = DEFAULT_CHANNEL,
    bitrate: int | None = None,
    can_filters: list[CanFilter] | None = None,
    ignore_config: bool = False,
    **kwargs: Any,
) -> can.BusABC:
    """``can.Bus`` for ``interface``/``channel`` (``bitrate`` when the interface sets one).

    ``can_filters`` are installed in the kernel where the interface supports it (SocketCAN) and
    applied by python-can otherwise. ``ignore_config=True`` ignores python-can's user
    configuration files (tests). Extra keyword arguments go to the interface (e.g.
    ``preserve_timestamps`` for ``virtual``). Failure raises :class:`ConfigError` naming the bus.
    """
    options: dict[str, Any] = dict(kwargs)
    if bitrate is not None:
        options["bitrate"] = bitrate
    where = f"CAN bus {interface}:{channel}"
    try:
        bus = can.Bus(
            interface=interface,
            channel=channel,
            can_filters=can_filters,
            ignore_config=ignore_config,
            **options,
        )
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as exc:
        raise ConfigError(f"cannot open: {exc}", source=where) from exc
    assert isinstance(bus, can.BusABC)
    return bus


def is_bus_off(bus: can.BusABC) -> bool:
    """True when the interface reports bus-off (``BusState.ERROR``); interfaces that cannot tell
    report it through error frames or failed sends instead."""
    try:
        state = bus.state
    except (NotImplementedError, can.CanError, OSError):
        return False
    return state is can.BusState.ERROR
