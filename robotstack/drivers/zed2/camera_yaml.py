"""Stereo calibration from YAML, read with ``cv2.FileStorage`` (parsed, never executed).

Two layouts:

- a ROS ``camera_info`` pair (what ``camera_calibration`` writes): one file per eye with
  ``image_width``, ``image_height``, ``camera_matrix``, ``distortion_coefficients``,
  ``rectification_matrix`` and ``projection_matrix`` as ``{rows, cols, data}``; the rectification
  is taken as given (R, P), as ``image_proc`` does;
- one OpenCV stereo file (``stereoCalibrate`` output): ``M1``/``K1``, ``D1``, ``M2``/``K2``,
  ``D2``, ``R``, ``T`` (m) as ``opencv-matrix`` and ``image_width``, ``image_height``;
  rectified here with ``stereoRectify``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from robotstack.drivers.zed2.rectify import Matrix, RectifiedProjections, Rectifier, StereoRig
from robotstack.errors import InputError


def _open(path: Path) -> cv2.FileStorage:
    if not path.is_file():
        raise InputError("calibration file not found", source=str(path))
    try:
        storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error as exc:
        raise InputError(f"not a readable YAML file: {exc.err}", source=str(path)) from None
    if not storage.isOpened():
        raise InputError("not a readable YAML file", source=str(path))
    return storage


def _values(storage: cv2.FileStorage, path: Path, key: str) -> Matrix:
    """The numbers of a node: ``opencv-matrix``, ROS ``{rows, cols, data}`` or a sequence."""
    node = storage.getNode(key)
    if node.empty():
        raise InputError("key missing", source=str(path), field=key)
    if node.isMap() and not node.getNode("data").empty():
        data = node.getNode("data")
        array = np.array([data.at(i).real() for i in range(data.size())], dtype=np.float64)
    elif node.isSeq():
        array = np.array([node.at(i).real() for i in range(node.size())], dtype=np.float64)
    else:
        matrix = node.mat()
        if matrix is None:
            raise InputError("not a matrix", source=str(path), field=key)
        array = np.asarray(matrix, dtype=np.float64).ravel()
    if not np.all(np.isfinite(array)):
        raise InputError("values are not all finite", source=str(path), field=key)
    return array


def _matrix(storage: cv2.FileStorage, path: Path, key: str, shape: tuple[int, int]) -> Matrix:
    array = _values(storage, path, key)
    if array.size != shape[0] * shape[1]:
        raise InputError(
            f"expected {shape[0]}x{shape[1]} = {shape[0] * shape[1]} values, got {array.size}",
            source=str(path),
            field=key,
        )
    return array.reshape(shape)


def _distortion(storage: cv2.FileStorage, path: Path, key: str) -> Matrix:
    array = _values(storage, path, key)
    if array.size not in (0, 4, 5, 8, 12, 14):
        raise InputError(
            f"expected 4, 5, 8, 12 or 14 coefficients, got {array.size}",
            source=str(path),
            field=key,
        )
    return array if array.size else np.zeros(5)


def _size(storage: cv2.FileStorage, path: Path) -> tuple[int, int]:
    size = []
    for key in ("image_width", "image_height"):
        node = storage.getNode(key)
        if node.empty() or not node.isInt():
            raise InputError("key missing or not an integer", source=str(path), field=key)
        value = int(node.real())
        if value <= 0:
            raise InputError(f"must be positive, got {value}", source=str(path), field=key)
        size.append(value)
    return size[0], size[1]


@dataclass(frozen=True)
class CameraInfo:
    """One eye of a ROS ``camera_info`` file: size (px), K, D, rectifying R, 3x4 projection P."""

    size: tuple[int, int]
    K: Matrix
    D: Matrix
    R: Matrix
    P: Matrix


def read_camera_info(path: Path | str) -> CameraInfo:
    """Read a ROS ``camera_info`` YAML file."""
    path = Path(path)
    storage = _open(path)
    try:
        return CameraInfo(
            _size(storage, path),
            _matrix(storage, path, "camera_matrix", (3, 3)),
            _distortion(storage, path, "distortion_coefficients"),
            _matrix(storage, path, "rectification_matrix", (3, 3)),
            _matrix(storage, path, "projection_matrix", (3, 4)),
        )
    finally:
        storage.release()


class RosStereoCalibration:
    """A left/right pair of ROS ``camera_info`` files."""

    def __init__(self, left: Path | str, right: Path | str) -> None:
        self.left = read_camera_info(left)
        self.right = read_camera_info(right)
        self.source = f"{left} + {right}"
        if self.left.size != self.right.size:
            raise InputError(
                f"eye sizes differ: {self.left.size} vs {self.right.size}", source=self.source
            )
        projections = RectifiedProjections(
            self.left.K, self.left.D, self.left.R, self.left.P,
            self.right.K, self.right.D, self.right.R, self.right.P,
        )  # fmt: skip
        self._rectifier = Rectifier.from_projections(
            projections, self.left.size, source=self.source
        )

    def rectifier(self, eye_size: tuple[int, int]) -> Rectifier:
        """The rectifier; ``eye_size`` must be the calibrated size."""
        if tuple(eye_size) != self.left.size:
            raise InputError(
                f"calibrated for {self.left.size[0]}x{self.left.size[1]}, frames are "
                f"{eye_size[0]}x{eye_size[1]}",
                source=self.source,
            )
        return self._rectifier


class OpenCvStereoCalibration:
    """One OpenCV stereo calibration file (``M1 D1 M2 D2 R T``, T in metres)."""

    def __init__(self, path: Path | str) -> None:
        path = Path(path)
        storage = _open(path)
        try:
            k1 = "M1" if not storage.getNode("M1").empty() else "K1"
            k2 = "M2" if not storage.getNode("M2").empty() else "K2"
            T = _matrix(storage, path, "T", (3, 1)).ravel()
            self.rig = StereoRig(
                _size(storage, path),
                _matrix(storage, path, k1, (3, 3)),
                _distortion(storage, path, "D1"),
                _matrix(storage, path, k2, (3, 3)),
                _distortion(storage, path, "D2"),
                _matrix(storage, path, "R", (3, 3)),
                T,
                str(path),
            )
        finally:
            storage.release()
        self.source = str(path)
        self._rectifier = Rectifier.from_rig(self.rig)

    def rectifier(self, eye_size: tuple[int, int]) -> Rectifier:
        """The rectifier; ``eye_size`` must be the calibrated size."""
        if tuple(eye_size) != self.rig.eye_size:
            raise InputError(
                f"calibrated for {self.rig.eye_size[0]}x{self.rig.eye_size[1]}, frames are "
                f"{eye_size[0]}x{eye_size[1]}",
                source=self.source,
            )
        return self._rectifier
