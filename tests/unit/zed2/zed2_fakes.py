"""A fake UVC camera for driving the capture loop with a manual clock."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from robotstack.clock import ManualClock


class FakeCamera:
    """The device behind the fake captures; survives re-opens, can be unplugged.

    Each grab advances ``clock`` by one frame period (the time spent waiting for the frame) and
    stamps the buffer ``latency_ns`` before the grab, in a device clock ``device_offset_ns``
    away from the stack clock. ``image`` is the side-by-side gray frame the Y samples carry.
    """

    def __init__(
        self,
        clock: ManualClock,
        image: NDArray[np.uint8],
        *,
        fps: float = 30.0,
        latency_ns: int = 2_000_000,
        device_offset_ns: int = 5_000_000_000,
        accept_size: tuple[int, int] | None = None,
    ) -> None:
        self.clock = clock
        self.image = image
        self.period_ns = round(1e9 / fps)
        self.latency_ns = latency_ns
        self.device_offset_ns = device_offset_ns
        self.accept_size = accept_size
        self.plugged = True
        self.opens = 0
        self.skip_next = 0
        self.pos_msec_override: float | None = None
        self.retrieve_delay_ns = 0
        self.captures: list[FakeCapture] = []

    def factory(self) -> FakeCapture:
        self.opens += 1
        capture = FakeCapture(self)
        self.captures.append(capture)
        return capture

    def buffer(self) -> NDArray[np.uint8]:
        chroma = np.full(self.image.shape, 128, dtype=np.uint8)
        return np.stack([self.image, chroma], axis=2)


class FakeCapture:
    """One opened handle (what ``cv2.VideoCapture`` would be)."""

    def __init__(self, camera: FakeCamera) -> None:
        self.camera = camera
        self.opened = camera.plugged
        self.props: dict[int, float] = {}
        self.set_log: list[int] = []
        self.released = False
        self._pos_msec = 0.0

    def isOpened(self) -> bool:
        return self.opened

    def set(self, propId: int, value: float) -> bool:
        self.set_log.append(propId)
        accept = self.camera.accept_size
        if accept is not None and propId == cv2.CAP_PROP_FRAME_WIDTH:
            value = accept[0]
        if accept is not None and propId == cv2.CAP_PROP_FRAME_HEIGHT:
            value = accept[1]
        self.props[propId] = value
        return True

    def get(self, propId: int) -> float:
        if propId == cv2.CAP_PROP_POS_MSEC:
            return self._pos_msec
        return self.props.get(propId, 0.0)

    def grab(self) -> bool:
        camera = self.camera
        if not camera.plugged or self.released:
            camera.clock.advance(camera.period_ns)
            return False
        frames = 1 + camera.skip_next
        camera.skip_next = 0
        camera.clock.advance(frames * camera.period_ns)
        device_ns = camera.clock.now_ns() - camera.latency_ns + camera.device_offset_ns
        self._pos_msec = (
            camera.pos_msec_override if camera.pos_msec_override is not None else device_ns / 1e6
        )
        return True

    def retrieve(self) -> tuple[bool, NDArray[np.uint8] | None]:
        self.camera.clock.advance(self.camera.retrieve_delay_ns)
        return True, self.camera.buffer()

    def release(self) -> None:
        self.released = True
