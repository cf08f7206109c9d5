"""The live view's WebSocket server: the subprotocol it accepts, the reason logged when a client
offering another one is refused, and the latched calibration a late subscriber gets."""

from __future__ import annotations

import base64
import json
import logging
import os
import socket
import time

import numpy as np
import pytest

from robotstack.clock import ManualClock
from robotstack.runtime.live_view import (
    HANDSHAKE_HINT,
    LIVE_SUBPROTOCOL,
    SDK_SERVER_LOGGER,
    forward_sdk_log,
)
from robotstack.runtime.recorder import McapRecorder
from robotstack.runtime.records import ImageRecord
from robotstack.stereo import StereoCalibration, StereoFrame


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def _upgrade(port: int, subprotocol: str) -> bytes:
    """The status line the server answers a WebSocket upgrade offering ``subprotocol`` with."""
    key = base64.b64encode(os.urandom(16)).decode()
    with socket.create_connection(("127.0.0.1", port), timeout=5.0) as conn:
        conn.sendall(
            (
                f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                f"Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: {subprotocol}\r\n\r\n"
            ).encode()
        )
        return conn.recv(4096).split(b"\r\n", 1)[0]


def test_old_subprotocol_is_refused_and_the_log_says_why(
    caplog: pytest.LogCaptureFixture,
) -> None:
    forward_sdk_log(logging.INFO)
    port = _free_port()
    clock = ManualClock(0)
    recorder = McapRecorder(None, clock=clock, wall_clock=clock, live=True, port=port)
    try:
        with caplog.at_level(logging.INFO, logger=SDK_SERVER_LOGGER):
            assert b"400" in _upgrade(port, "foxglove.websocket.v1")
            assert b"101" in _upgrade(port, LIVE_SUBPROTOCOL)
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline and not any(
                "handshake failed" in r.getMessage() for r in caplog.records
            ):
                time.sleep(0.05)
    finally:
        recorder.close()
    refused = [r.getMessage() for r in caplog.records if "handshake failed" in r.getMessage()]
    assert refused and HANDSHAKE_HINT in refused[0]


class _Client:
    """A minimal Foxglove WebSocket client (RFC 6455 frames, unfragmented): enough to read the
    advertisements, subscribe and read message data."""

    def __init__(self, port: int) -> None:
        self.conn = socket.create_connection(("127.0.0.1", port), timeout=5.0)
        key = base64.b64encode(os.urandom(16)).decode()
        self.conn.sendall(
            (
                f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                f"Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: {LIVE_SUBPROTOCOL}\r\n\r\n"
            ).encode()
        )
        response = b""
        while b"\r\n\r\n" not in response:
            response += self.conn.recv(1)
        assert b" 101 " in response.split(b"\r\n", 1)[0]

    def _exact(self, n: int) -> bytes:
        data = b""
        while len(data) < n:
            chunk = self.conn.recv(n - len(data))
            assert chunk, "connection closed"
            data += chunk
        return data

    def read(self) -> tuple[int, bytes]:
        """The next frame: (opcode, payload)."""
        head = self._exact(2)
        length = head[1] & 0x7F
        if length == 126:
            length = int.from_bytes(self._exact(2), "big")
        elif length == 127:
            length = int.from_bytes(self._exact(8), "big")
        return head[0] & 0x0F, self._exact(length)

    def send_text(self, text: str) -> None:
        payload = text.encode()
        mask = os.urandom(4)
        assert len(payload) < 126
        masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
        self.conn.sendall(bytes([0x81, 0x80 | len(payload)]) + mask + masked)

    def close(self) -> None:
        self.conn.close()


def test_a_late_live_subscriber_gets_the_latched_calibration() -> None:
    port = _free_port()
    clock = ManualClock(0)
    recorder = McapRecorder(None, clock=clock, wall_clock=clock, live=True, port=port)
    image = np.zeros((48, 64), dtype=np.uint8)
    calibration = StereoCalibration(
        width=64, height=48, fx=50.0, fy=50.0, cx=32.0, cy=24.0, baseline_m=0.12
    )
    recorder.record(ImageRecord(0, StereoFrame(0, image, image, calibration, 0)))
    client = _Client(port)  # connects after the one calibration message was logged
    try:
        channel_id = None
        while channel_id is None:
            opcode, payload = client.read()
            if opcode == 1 and json.loads(payload).get("op") == "advertise":
                for channel in json.loads(payload)["channels"]:
                    if channel["topic"] == "/camera/left/calibration":
                        channel_id = channel["id"]
        client.send_text(
            json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": channel_id}]})
        )
        while True:
            opcode, payload = client.read()
            if opcode == 2 and payload[0] == 0x01:  # binary message data
                assert int.from_bytes(payload[1:5], "little") == 7
                assert len(payload) > 13
                break
    finally:
        client.close()
        recorder.close()
