"""Helpers of the Zenoh loopback tests: a free TCP port, and waiting for a link to deliver."""

from __future__ import annotations

import contextlib
import socket
import threading
from collections.abc import Callable, Iterator
from typing import Any

from robotstack.zenoh_session import open_session


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_until(
    condition: Callable[[], bool], action: Callable[[], None], *, timeout_s: float = 5.0
) -> bool:
    """Repeat ``action`` every 50 ms until ``condition`` holds or ``timeout_s`` passed (a link
    needs a moment to come up); whether it held at the end."""
    event = threading.Event()
    for _ in range(int(timeout_s / 0.05)):
        action()
        if condition():
            return True
        event.wait(0.05)
    return condition()


@contextlib.contextmanager
def loopback_sessions() -> Iterator[tuple[Any, Any]]:
    """Two Zenoh sessions linked on loopback TCP: ``(listening, connecting)``; closed after."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    listening = open_session(listen=[endpoint])
    try:
        connecting = open_session(connect=[endpoint])
        try:
            yield listening, connecting
        finally:
            connecting.close()
    finally:
        listening.close()
