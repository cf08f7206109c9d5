"""Pick the calibration reader by file type: ZED ``.conf``, YAML (ROS pair or OpenCV stereo),
KITTI ``calib.txt``. Each gives a rectifier per eye size, computed once."""

from __future__ import annotations

from pathlib import Path

import cv2

from robotstack.drivers.zed2.camera_yaml import OpenCvStereoCalibration, RosStereoCalibration
from robotstack.drivers.zed2.pipeline import RectifierFor
from robotstack.drivers.zed2.rectify import Rectifier
from robotstack.drivers.zed2.zed_conf import ZedFactoryCalibration
from robotstack.errors import InputError
from robotstack.kitti import read_kitti_projections
from robotstack.stereo import rectified_calibration

#: Where the ZED SDK keeps factory calibration files, then robotstack's own folder.
ZED_CALIBRATION_DIRS = (Path("/usr/local/zed/settings"), Path.home() / ".robotstack" / "calib")


class KittiCalibration:
    """A KITTI ``calib.txt``: the images are already rectified, so rectification is a size check."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        self.P0, self.P1 = read_kitti_projections(self.path)

    def rectifier(self, eye_size: tuple[int, int]) -> Rectifier:
        """A pass-through rectifier carrying the calibration for images of ``eye_size``."""
        calibration = rectified_calibration(self.P0, self.P1, eye_size, source=str(self.path))
        return Rectifier(calibration, None)


def _has_key(path: Path, key: str) -> bool:
    storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        return storage.isOpened() and not storage.getNode(key).empty()
    finally:
        storage.release()


def load_calibration(path: Path | str, right: Path | str | None = None) -> RectifierFor:
    """The rectifier provider for a calibration file.

    ``.conf``: ZED factory file. ``.yaml``/``.yml``: a ROS ``camera_info`` (left; ``right`` names
    the right eye's file) or an OpenCV stereo file. ``.txt``: KITTI ``calib.txt``.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("calibration file not found", source=str(path))
    suffix = path.suffix.lower()
    if suffix == ".conf":
        return ZedFactoryCalibration(path).rectifier
    if suffix in (".yaml", ".yml"):
        if _has_key(path, "camera_matrix"):
            if right is None:
                raise InputError(
                    "a ROS camera_info file holds one eye; name the right eye's file too "
                    "(calib_right=...)",
                    source=str(path),
                )
            return RosStereoCalibration(path, right).rectifier
        return OpenCvStereoCalibration(path).rectifier
    if suffix == ".txt":
        return KittiCalibration(path).rectifier
    raise InputError(
        "unknown calibration type (expected .conf, .yaml/.yml or KITTI .txt)", source=str(path)
    )


def find_factory_calibration(
    serial: str, dirs: tuple[Path, ...] = ZED_CALIBRATION_DIRS
) -> Path | None:
    """``SN<serial>.conf`` in the first of ``dirs`` that has it, or ``None``."""
    for directory in dirs:
        candidate = directory / f"SN{serial}.conf"
        if candidate.is_file():
            return candidate
    return None
