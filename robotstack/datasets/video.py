"""Side-by-side recordings: a lossless video of raw (unrectified) frames plus a stamp sidecar.

``run.mkv`` holds the frames (FFV1 lossless by default, or MJPG; grayscale unless colour was
asked for); ``run.stamps.csv``
holds one line per frame, ``sequence,stamp_ns,original_stamp_ns`` (stack clock ns, the camera's
own clock ns or empty). The calibration may sit beside them as ``run.calib.<ext>``.
"""

from __future__ import annotations

import csv
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np
from numpy.typing import NDArray

from robotstack.clock import seconds_to_ns
from robotstack.errors import InputError
from robotstack.stereo import StereoCalibration, StereoFrame
from robotstack.textfile import read_csv_rows

SIDECAR_COLUMNS = ("sequence", "stamp_ns", "original_stamp_ns")
#: Codecs a recording may use: FFV1 (lossless; ~23 ms CPU per HD720 gray frame here) and
#: MJPG (lossy, ~8 ms).
RECORD_CODECS = ("FFV1", "MJPG")


class DecodedPair(Protocol):
    """Rectified grayscale eyes of one frame and, when asked for, the rectified BGR left eye."""

    @property
    def left(self) -> NDArray[np.uint8]: ...
    @property
    def right(self) -> NDArray[np.uint8]: ...
    @property
    def color_left(self) -> NDArray[np.uint8] | None: ...


class SideBySideDecoder(Protocol):
    """Turns one side-by-side frame of a fixed size into a rectified pair (the camera driver's
    decode-split-rectify path, e.g. :class:`robotstack.drivers.zed2.pipeline.StereoDecoder`)."""

    @property
    def calibration(self) -> StereoCalibration:
        """Rectified intrinsics of the pairs it returns."""
        ...

    def __call__(self, buffer: NDArray[np.uint8]) -> DecodedPair: ...


#: Builds the decoder for side-by-side frames of ``(width, height)`` px (both eyes together).
DecoderFor = Callable[[int, int], SideBySideDecoder]


def sidecar_path(video: Path) -> Path:
    """``run.mkv`` -> ``run.stamps.csv``."""
    return video.with_name(video.stem + ".stamps.csv")


def calibration_sibling(video: Path) -> Path | None:
    """An existing ``run.calib.*`` beside ``run.mkv``, or ``None``."""
    matches = sorted(video.parent.glob(video.stem + ".calib.*"))
    return matches[0] if matches else None


@dataclass(frozen=True, slots=True)
class StampRow:
    """One sidecar line."""

    sequence: int
    stamp_ns: int
    original_stamp_ns: int | None


def read_sidecar(path: Path) -> list[StampRow]:
    """Parse a stamp sidecar; :class:`InputError` naming file, line and column on bad input."""
    lines = read_csv_rows(path)
    header = lines[0][1] if lines else None
    if header is None or tuple(h.strip() for h in header) != SIDECAR_COLUMNS:
        raise InputError(f"header must be {','.join(SIDECAR_COLUMNS)}", source=f"{path}:1")
    rows: list[StampRow] = []
    for line, fields in lines[1:]:
        if not fields:
            continue
        where = f"{path}:{line}"
        if len(fields) != 3:
            raise InputError(f"expected 3 columns, got {len(fields)}", source=where)
        values: list[int | None] = []
        for name, text_value in zip(SIDECAR_COLUMNS, fields, strict=True):
            stripped = text_value.strip()
            if not stripped and name == "original_stamp_ns":
                values.append(None)
                continue
            try:
                values.append(int(stripped))
            except ValueError:
                raise InputError(
                    f"not an integer: {stripped!r}", source=where, field=name
                ) from None
        sequence, stamp, original = values
        assert sequence is not None and stamp is not None
        if rows and (sequence <= rows[-1].sequence or stamp <= rows[-1].stamp_ns):
            raise InputError("sequence and stamp must strictly increase", source=where)
        rows.append(StampRow(sequence, stamp, original))
    return rows


class Recorder:
    """Writes raw side-by-side frames (gray (H, W) or BGR (H, W, 3) uint8) and the sidecar.

    The sidecar is flushed per frame, so an interrupted recording stays readable up to the last
    written frame.
    """

    def __init__(
        self,
        path: Path | str,
        frame_size: tuple[int, int],
        fps: float,
        *,
        color: bool = False,
        codec: str = "FFV1",
    ) -> None:
        self.path = Path(path)
        if codec not in RECORD_CODECS:
            raise InputError(
                f"codec must be one of {', '.join(RECORD_CODECS)}, got {codec!r}", field="codec"
            )
        self.frame_size = frame_size
        self.color = color
        self._writer = cv2.VideoWriter(
            str(self.path), cv2.VideoWriter.fourcc(*codec), fps, frame_size, color
        )
        if not self._writer.isOpened():
            raise InputError(
                f"OpenCV cannot write {codec} video here (use .mkv or .avi)",
                source=str(self.path),
            )
        self._sidecar = sidecar_path(self.path).open("w", encoding="utf-8", newline="")
        self._csv = csv.writer(self._sidecar)
        self._csv.writerow(SIDECAR_COLUMNS)
        self.frames = 0

    def write(
        self,
        image: NDArray[np.uint8],
        *,
        sequence: int,
        stamp_ns: int,
        original_stamp_ns: int | None,
    ) -> None:
        """Append one frame and its stamps."""
        expected = (self.frame_size[1], self.frame_size[0]) + ((3,) if self.color else ())
        if image.shape != expected or image.dtype != np.uint8:
            raise InputError(
                f"frame {image.dtype} {image.shape} does not match the recording {expected}",
                source=str(self.path),
            )
        self._writer.write(image)
        self._csv.writerow(
            (sequence, stamp_ns, "" if original_stamp_ns is None else original_stamp_ns)
        )
        self._sidecar.flush()
        self.frames += 1

    def close(self) -> None:
        """Finish the video and the sidecar. Safe to call twice."""
        self._writer.release()
        if not self._sidecar.closed:
            self._sidecar.close()


class VideoFileSource:
    """A :class:`~robotstack.stereo.StereoSource` over a side-by-side video.

    ``decoder_for`` gets the frame size the file shows and returns the decoder its frames go
    through (the same decode-split-rectify path as the live camera), so the mode (and
    calibration section) follows from the frame size. Stamps come from the sidecar when present
    (``stamp_ns`` as recorded on the stack clock of the recording); without one from the
    container's frame times (``CAP_PROP_POS_MSEC``), with ``original_stamp_ns`` ``None``.
    A file that ends before the sidecar's last line (or, without a sidecar, before the frame
    count in its header) is an error, not a short run, unless ``accept_short`` (a recording
    that was cut short, read as far as it goes).
    """

    def __init__(
        self, path: Path | str, decoder_for: DecoderFor, *, accept_short: bool = False
    ) -> None:
        self.path = Path(path)
        self._accept_short = accept_short
        if not self.path.is_file():
            raise InputError("video file not found", source=str(self.path))
        self._capture = cv2.VideoCapture(str(self.path))
        if not self._capture.isOpened():
            raise InputError("OpenCV cannot open this video", source=str(self.path))
        width = int(self._capture.get(cv2.CAP_PROP_FRAME_WIDTH))
        height = int(self._capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
        if width <= 0 or height <= 0 or width % 2:
            raise InputError(f"frame size {width}x{height} is not side-by-side", source=str(path))
        try:
            self._decoder = decoder_for(width, height)
        except InputError as exc:  # the frame size is the video's: name it first
            raise InputError(
                f"its {width}x{height} frames ({width // 2}x{height} per eye) cannot be decoded: "
                f"{exc}",
                source=str(self.path),
            ) from exc
        sidecar = sidecar_path(self.path)
        self._stamps = read_sidecar(sidecar) if sidecar.is_file() else None
        self._sidecar = sidecar
        reported = int(self._capture.get(cv2.CAP_PROP_FRAME_COUNT))
        #: Frames the file should hold: the sidecar's lines, else the container's count
        #: (``None`` when it gives none).
        self.expected_frames: int | None = (
            len(self._stamps) if self._stamps is not None else reported if reported > 0 else None
        )
        self._index = 0
        self._closed = False

    @property
    def calibration(self) -> StereoCalibration:
        """Rectified intrinsics of the file's frames."""
        return self._decoder.calibration

    def read(self) -> StereoFrame | None:
        """The next frame, or ``None`` at the end of the file; :class:`InputError` when the file
        ends before :attr:`expected_frames` (truncated or corrupt: the decoder stops early)."""
        if self._closed:
            return None
        if not self._capture.grab():
            expected = self.expected_frames
            if expected is not None and self._index < expected and not self._accept_short:
                counted = "stamp lines" if self._stamps is not None else "frames in its header"
                raise InputError(
                    f"the video ends after {self._index} of its {expected} {counted}: it is "
                    "truncated or corrupt (the decoder's own message, if any, is printed above); "
                    "a recording that was cut short can be read as far as it goes with "
                    "video:FILE?partial=1",
                    source=str(self.path),
                )
            return None
        pos_msec = self._capture.get(cv2.CAP_PROP_POS_MSEC)
        ok, buffer = self._capture.retrieve()
        if not ok or buffer is None:
            raise InputError("cannot decode frame", source=f"{self.path} frame {self._index}")
        if self._stamps is not None:
            if self._index >= len(self._stamps):
                raise InputError(
                    f"no stamp for frame {self._index} ({len(self._stamps)} lines)",
                    source=str(self._sidecar),
                )
            row = self._stamps[self._index]
            sequence, stamp_ns, original_ns = row.sequence, row.stamp_ns, row.original_stamp_ns
        else:
            sequence, stamp_ns, original_ns = self._index, seconds_to_ns(pos_msec / 1000), None
        try:
            pair = self._decoder(np.asarray(buffer, dtype=np.uint8))
        except InputError as exc:
            raise InputError(str(exc), source=f"{self.path} frame {self._index}") from exc
        self._index += 1
        return StereoFrame(
            stamp_ns, pair.left, pair.right, self.calibration, sequence, original_ns,
            pair.color_left,
        )  # fmt: skip

    def close(self) -> None:
        """Release the file. Safe to call twice."""
        self._closed = True
        self._capture.release()
