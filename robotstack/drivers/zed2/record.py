"""Record the live camera: every new raw frame of a capture loop, as gray or BGR, to a writer
(a side-by-side video, :class:`robotstack.datasets.video.Recorder`)."""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from robotstack.clock import Clock
from robotstack.drivers.zed2.capture import CaptureLoop
from robotstack.drivers.zed2.decode import to_bgr, to_gray


class FrameWriter(Protocol):
    """Where recorded side-by-side frames go."""

    @property
    def frame_size(self) -> tuple[int, int]:
        """``(width, height)`` of the frames it takes (px, both eyes)."""
        ...

    @property
    def color(self) -> bool:
        """Whether it takes BGR (H, W, 3) frames rather than gray (H, W)."""
        ...

    @property
    def frames(self) -> int:
        """Frames written so far."""
        ...

    def write(
        self,
        image: NDArray[np.uint8],
        *,
        sequence: int,
        stamp_ns: int,
        original_stamp_ns: int | None,
    ) -> None:
        """Append one frame and its stamps."""
        ...


def record_live(
    loop: CaptureLoop,
    recorder: FrameWriter,
    *,
    clock: Clock,
    deadline_ns: int | None = None,
    max_frames: int | None = None,
    poll_s: float = 0.1,
) -> None:
    """Write every new frame ``loop`` captures (stepped by a running ``CaptureThread``)
    until ``deadline_ns`` on ``clock`` or ``max_frames`` frames; raw buffers are turned into
    gray or BGR images as the recorder wants."""
    width, height = recorder.frame_size
    convert = to_bgr if recorder.color else to_gray
    while deadline_ns is None or clock.now_ns() < deadline_ns:
        if max_frames is not None and recorder.frames >= max_frames:
            return
        raw = loop.wait_frame(poll_s)
        if raw is None:
            continue
        recorder.write(
            convert(raw.buffer, width, height),
            sequence=raw.sequence,
            stamp_ns=raw.stamp_ns,
            original_stamp_ns=raw.original_stamp_ns,
        )
