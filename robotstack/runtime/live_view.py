"""The live view's WebSocket server (the Foxglove SDK's): starting it on a host and port, the
subprotocol it speaks, the SDK's log forwarded with the reason a client was refused, and the
listener that re-sends latched messages to a client that subscribes late."""

from __future__ import annotations

import logging
from collections.abc import Callable

import foxglove
from foxglove.websocket import ChannelView, Client, ServerListener, WebSocketServer

from robotstack.errors import ConfigError

#: The WebSocket subprotocol the SDK's live server accepts (a client offering only the older
#: ``foxglove.websocket.v1`` is refused with HTTP 400).
LIVE_SUBPROTOCOL = "foxglove.sdk.v1"
#: The Python logger the SDK's WebSocket server logs to (once :func:`forward_sdk_log` ran).
SDK_SERVER_LOGGER = "foxglove.websocket.server"
HANDSHAKE_HINT = (
    f"the server speaks only the {LIVE_SUBPROTOCOL} subprotocol; a viewer that offers only "
    "foxglove.websocket.v1 (older Foxglove Studio, Lichtblick 1.21 and older, "
    "@foxglove/ws-protocol clients) is refused with HTTP 400 (docs/recording.md, Live view)"
)


class _HandshakeHint(logging.Filter):
    """Adds the likely reason to the SDK's bare "handshake failed" (it gives none)."""

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        if "handshake failed" in message and HANDSHAKE_HINT not in message:
            record.msg, record.args = f"{message} ({HANDSHAKE_HINT})", None
        return True


def forward_sdk_log(level: int = logging.INFO) -> None:
    """Forward the Foxglove SDK's own log (clients connecting, refused handshakes with
    :data:`HANDSHAKE_HINT`) to Python's ``logging`` at ``level``; call it before the first
    recorder opens (the SDK takes only its first call, before any sink starts)."""
    logger = logging.getLogger(SDK_SERVER_LOGGER)
    if not any(isinstance(f, _HandshakeHint) for f in logger.filters):
        logger.addFilter(_HandshakeHint())
    foxglove.set_log_level(level)


class Latch(ServerListener):
    """The live server's listener: re-sends a latched channel's newest message to a client that
    subscribes to it (:meth:`robotstack.runtime.recorder.McapRecorder.resend`)."""

    def __init__(self, resend: Callable[[str], None]) -> None:
        self._resend = resend

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        self._resend(channel.topic)


def start_server(
    host: str, port: int, context: foxglove.Context, listener: Latch
) -> WebSocketServer:
    """The live view's WebSocket server on ``host:port``; a port that is taken or a host that
    cannot be bound is a :class:`ConfigError` naming ``--foxglove-host``/``--foxglove-port``."""
    try:
        return foxglove.start_server(
            name="robotstack", host=host, port=port, context=context, server_listener=listener
        )
    except RuntimeError as exc:  # the SDK reports every bind failure as a RuntimeError
        raise ConfigError(
            f"cannot serve the Foxglove live view on {host}:{port} ({exc}); "
            "choose a free port with --foxglove-port",
            source="--foxglove-port",
        ) from exc
