"""Recorded datasets: a folder the stack can replay as a stereo source (``dataset:DIR``).

Layout (format ``robotstack-dataset``, version 1)::

    DIR/metadata.json     world, condition, route, seed, calibration, camera mount, files, counts
    DIR/frames.csv        sequence,stamp_ns,left,right   (one row per stereo frame, paths relative)
    DIR/left/000000.png   rectified grey left eye (8-bit PNG), DIR/right/000000.png the right eye
    DIR/groundtruth.tum   base_link in the world (map) frame at every frame stamp (TUM, seconds)
    DIR/odometry.tum      wheel odometry odom->base_link at every feedback frame (TUM)
    DIR/can.log           the CAN traffic, both directions (candump format, python-can Logger)

Stamps are the recording's own clock (seconds in TUM and candump, integer ns in frames.csv),
starting at 0 when the recording started. Files are parsed, never executed; every error names the
file and the field or row.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
from numpy.typing import NDArray

from robotstack.clock import Clock
from robotstack.errors import InputError
from robotstack.ranges import COUNT, FINITE, check_value
from robotstack.stereo import StereoCalibration, StereoFrame
from robotstack.textfile import read_csv_rows, read_text
from robotstack.tum import Trajectory, read_tum, write_tum

if TYPE_CHECKING:
    from robotstack.sources import SourceSpec

FORMAT = "robotstack-dataset"
VERSION = 1
METADATA = "metadata.json"
FRAMES = "frames.csv"
FRAME_COLUMNS = ("sequence", "stamp_ns", "left", "right")
CALIBRATION_KEYS = ("width", "height", "fx", "fy", "cx", "cy", "baseline_m")


def calibration_to_dict(calibration: StereoCalibration) -> dict[str, float | int]:
    """The calibration as plain JSON values."""
    return {key: getattr(calibration, key) for key in CALIBRATION_KEYS}


def calibration_from_dict(data: object, *, source: str) -> StereoCalibration:
    """A :class:`StereoCalibration` from ``metadata.json``'s ``calibration`` table."""
    if not isinstance(data, Mapping):
        raise InputError("must be an object", source=source, field="calibration")
    values: dict[str, Any] = {}
    for key in CALIBRATION_KEYS:
        value: Any = data.get(key)
        size = key in ("width", "height")
        allowed = COUNT if size else FINITE
        check_value(value, allowed, f"calibration.{key}", source=source, error=InputError)
        values[key] = int(value) if size else float(value)
    try:
        return StereoCalibration(**values)
    except InputError as exc:
        raise InputError(str(exc), source=source, field="calibration") from exc


class DatasetWriter:
    """Writes a dataset folder frame by frame; :meth:`finish` writes the trajectories and the
    metadata last, so a folder without ``metadata.json`` is an unfinished recording."""

    def __init__(self, path: str | Path, *, calibration: StereoCalibration) -> None:
        self.path = Path(path)
        if (self.path / METADATA).exists():
            raise InputError("a dataset already exists here", source=str(self.path))
        (self.path / "left").mkdir(parents=True, exist_ok=True)
        (self.path / "right").mkdir(parents=True, exist_ok=True)
        self.calibration = calibration
        self._rows: list[tuple[int, int, str, str]] = []

    def add_frame(self, frame: StereoFrame) -> None:
        """Write one stereo pair (PNG, fast compression)."""
        if frame.calibration != self.calibration:
            raise InputError(
                "frame calibration differs from the dataset's",
                source=f"stereo frame {frame.sequence}",
            )
        name = f"{len(self._rows):06d}.png"
        for eye, image in (("left", frame.left), ("right", frame.right)):
            target = self.path / eye / name
            if not cv2.imwrite(str(target), image, [cv2.IMWRITE_PNG_COMPRESSION, 1]):
                raise InputError("cannot write image", source=str(target))
        self._rows.append((frame.sequence, frame.stamp_ns, f"left/{name}", f"right/{name}"))

    @property
    def frame_count(self) -> int:
        """Frames written so far."""
        return len(self._rows)

    def finish(
        self,
        *,
        metadata: Mapping[str, Any],
        T_base_cam: NDArray[np.float64],
        trajectories: Mapping[str, Trajectory],
        extra_files: Mapping[str, str] | None = None,
    ) -> Path:
        """Write ``frames.csv``, the TUM files (name -> trajectory, e.g. ``groundtruth``) and
        ``metadata.json``; returns the metadata path."""
        with (self.path / FRAMES).open("w", newline="", encoding="utf-8") as handle:
            writer = csv.writer(handle)
            writer.writerow(FRAME_COLUMNS)
            writer.writerows(self._rows)
        files: dict[str, str] = {"frames": FRAMES}
        for name, trajectory in trajectories.items():
            write_tum(self.path / f"{name}.tum", trajectory)
            files[name] = f"{name}.tum"
        files.update(extra_files or {})
        document = {
            "format": FORMAT,
            "version": VERSION,
            **metadata,
            "frame_count": len(self._rows),
            "calibration": calibration_to_dict(self.calibration),
            "T_base_cam": np.asarray(T_base_cam, dtype=np.float64).tolist(),
            "files": files,
        }
        target = self.path / METADATA
        tmp = target.with_name(target.name + ".tmp")
        tmp.write_text(json.dumps(document, indent=2) + "\n", encoding="utf-8")
        tmp.replace(target)
        return target


@dataclass(frozen=True)
class FrameRow:
    """One row of ``frames.csv``."""

    sequence: int
    stamp_ns: int
    left: Path
    right: Path


class Dataset:
    """A recorded dataset folder, checked on open: ``metadata`` (the parsed JSON),
    ``calibration``, ``T_base_cam``, ``frames`` (rows), and the trajectories on demand."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        meta_path = self.path / METADATA
        source = str(meta_path)
        if not meta_path.is_file():
            raise InputError(f"not a dataset folder: no {METADATA}", source=source)
        try:
            metadata = json.loads(read_text(meta_path))
        except json.JSONDecodeError as exc:
            raise InputError(f"not valid JSON: {exc}", source=source) from exc
        if not isinstance(metadata, dict):
            raise InputError("must be a JSON object", source=source)
        if metadata.get("format") != FORMAT:
            raise InputError(
                f"not a {FORMAT} file: {metadata.get('format')!r}", source=source, field="format"
            )
        if metadata.get("version") != VERSION:
            raise InputError(
                f"unsupported version {metadata.get('version')!r} (this reader knows {VERSION})",
                source=source,
                field="version",
            )
        self.metadata: dict[str, Any] = metadata
        self.calibration = calibration_from_dict(metadata.get("calibration"), source=source)
        mount = np.asarray(metadata.get("T_base_cam"), dtype=object)
        try:
            self.T_base_cam = np.array(mount.tolist(), dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise InputError(
                "must be a 4x4 array of numbers", source=source, field="T_base_cam"
            ) from exc
        if self.T_base_cam.shape != (4, 4) or not np.isfinite(self.T_base_cam).all():
            raise InputError("must be a 4x4 array of numbers", source=source, field="T_base_cam")
        files = metadata.get("files")
        if not isinstance(files, dict) or not all(isinstance(v, str) for v in files.values()):
            raise InputError("must map names to relative paths", source=source, field="files")
        self.files: dict[str, str] = files
        self.frames = self._read_frames()

    def file(self, name: str) -> Path:
        """Path of a named file (``groundtruth``, ``odometry``, ``can_log``...)."""
        try:
            relative = self.files[name]
        except KeyError:
            raise InputError(
                f"the dataset has no {name!r} file (has: {', '.join(sorted(self.files))})",
                source=str(self.path / METADATA),
                field="files",
            ) from None
        return self._inside(relative, str(self.path / METADATA))

    def _inside(self, relative: str, source: str) -> Path:
        candidate = (self.path / relative).resolve()
        if self.path.resolve() not in candidate.parents:
            raise InputError(f"path {relative!r} leaves the dataset folder", source=source)
        return candidate

    def _read_frames(self) -> list[FrameRow]:
        path = self.path / self.files.get("frames", FRAMES)
        rows: list[FrameRow] = []
        lines = read_csv_rows(path)
        if not lines or tuple(lines[0][1]) != FRAME_COLUMNS:
            raise InputError(f"header must be {','.join(FRAME_COLUMNS)}", source=str(path))
        for number, row in lines[1:]:
            where = f"{path}:{number}"
            if len(row) != len(FRAME_COLUMNS):
                raise InputError(
                    f"expected {len(FRAME_COLUMNS)} columns, got {len(row)}", source=where
                )
            try:
                sequence, stamp = int(row[0]), int(row[1])
            except ValueError:
                raise InputError(
                    "sequence and stamp_ns must be integers", source=where, field="stamp_ns"
                ) from None
            if rows and (stamp <= rows[-1].stamp_ns or sequence <= rows[-1].sequence):
                raise InputError(
                    "stamps and sequence numbers must increase", source=where, field="stamp_ns"
                )
            rows.append(
                FrameRow(sequence, stamp, self._inside(row[2], where), self._inside(row[3], where))
            )
        expected = self.metadata.get("frame_count")
        if expected is not None and expected != len(rows):
            raise InputError(f"{len(rows)} frame rows, metadata says {expected}", source=str(path))
        return rows

    def ground_truth(self) -> Trajectory:
        """Base poses in the world frame at the frame stamps."""
        return read_tum(self.file("groundtruth"))

    def odometry(self) -> Trajectory:
        """Wheel odometry (odom -> base_link) at the feedback stamps."""
        return read_tum(self.file("odometry"))

    def load_frame(self, index: int) -> StereoFrame:
        """Frame ``index`` (0-based row) as a :class:`StereoFrame` with the recorded stamp."""
        row = self.frames[index]
        left = _read_grey(row.left, self.calibration)
        right = _read_grey(row.right, self.calibration)
        return StereoFrame(
            row.stamp_ns,
            left,
            right,
            self.calibration,
            row.sequence,
            original_stamp_ns=row.stamp_ns,
        )


def _read_grey(path: Path, calibration: StereoCalibration) -> NDArray[np.uint8]:
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputError("cannot read image", source=str(path))
    if image.dtype != np.uint8 or image.shape != (calibration.height, calibration.width):
        raise InputError(
            f"expected a {calibration.width}x{calibration.height} 8-bit grey image, got "
            f"{image.dtype} {image.shape}",
            source=str(path),
        )
    return np.asarray(image, np.uint8)


class DatasetSource:
    """A dataset replayed as a :class:`StereoSource`.

    ``stamps="recorded"`` (default) delivers the recorded stamps; ``"clock"`` stamps each frame
    with the clock's time at read (kept strictly increasing) and keeps the recorded one as
    ``original_stamp_ns``. ``step`` takes every n-th frame, ``limit`` stops after that many."""

    def __init__(
        self,
        dataset: Dataset,
        *,
        clock: Clock,
        stamps: str = "recorded",
        step: int = 1,
        limit: int | None = None,
    ) -> None:
        if stamps not in ("recorded", "clock"):
            raise InputError(f"stamps must be recorded or clock, got {stamps!r}", field="stamps")
        self.dataset = dataset
        self.clock = clock
        self.stamps = stamps
        indices = range(0, len(dataset.frames), step)
        self._indices = list(indices)[: limit if limit is not None else None]
        self._next = 0
        self._last_stamp_ns: int | None = None
        self._closed = False

    @property
    def calibration(self) -> StereoCalibration:
        """Rectified intrinsics of the recording."""
        return self.dataset.calibration

    @property
    def T_base_cam(self) -> NDArray[np.float64]:
        """Camera mount of the recording (left eye optical frame -> base_link)."""
        return self.dataset.T_base_cam

    def __len__(self) -> int:
        return len(self._indices)

    def read(self) -> StereoFrame | None:
        """The next frame, or ``None`` at the end (or once closed)."""
        if self._closed or self._next >= len(self._indices):
            return None
        frame = self.dataset.load_frame(self._indices[self._next])
        self._next += 1
        if self.stamps == "clock":
            stamp = self.clock.now_ns()
            if self._last_stamp_ns is not None and stamp <= self._last_stamp_ns:
                stamp = self._last_stamp_ns + 1
            self._last_stamp_ns = stamp
            frame = StereoFrame(
                stamp,
                frame.left,
                frame.right,
                frame.calibration,
                frame.sequence,
                original_stamp_ns=frame.stamp_ns,
            )
        return frame

    def close(self) -> None:
        """Stop delivering frames (safe to call twice)."""
        self._closed = True


def _positive_int(spec: SourceSpec, key: str) -> int | None:
    text = spec.take(key)
    if text is None:
        return None
    if not text.isdigit() or int(text) <= 0:
        raise spec.error(f"must be a positive integer, got {text!r}", key)
    return int(text)


def open_dataset(spec: SourceSpec, *, clock: Clock) -> DatasetSource:
    """Open ``dataset:DIR?stamps=recorded&step=1&limit=N``."""
    spec.check_known({"stamps", "step", "limit"})
    if not spec.target:
        raise spec.error("give the dataset folder: dataset:DIR")
    return DatasetSource(
        Dataset(spec.target),
        clock=clock,
        stamps=spec.take("stamps", "recorded") or "recorded",
        step=_positive_int(spec, "step") or 1,
        limit=_positive_int(spec, "limit"),
    )
