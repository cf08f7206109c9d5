from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from robotstack.drivers.zed2.calibration import load_calibration
from robotstack.drivers.zed2.modes import MODES
from robotstack.drivers.zed2.rectify import stereo_rectify
from robotstack.drivers.zed2.zed_conf import ZedFactoryCalibration
from robotstack.errors import InputError

VGA = MODES["VGA"]


def _flow(values: NDArray[np.float64]) -> str:
    return "[" + ", ".join(repr(float(v)) for v in np.ravel(values)) + "]"


def _camera_info(path: Path, K: NDArray[np.float64], D: NDArray[np.float64],
                 R: NDArray[np.float64], P: NDArray[np.float64]) -> None:  # fmt: skip
    path.write_text(
        "image_width: 672\nimage_height: 376\ncamera_name: zed\n"
        f"camera_matrix:\n  rows: 3\n  cols: 3\n  data: {_flow(K)}\n"
        "distortion_model: plumb_bob\n"
        f"distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: {_flow(D)}\n"
        f"rectification_matrix:\n  rows: 3\n  cols: 3\n  data: {_flow(R)}\n"
        f"projection_matrix:\n  rows: 3\n  cols: 4\n  data: {_flow(P)}\n"
    )


def test_ros_camera_info_pair_matches_the_factory_file(
    tmp_path: Path, conf_path: Path, vga_pair: tuple[NDArray[np.uint8], NDArray[np.uint8]]
) -> None:
    zed = ZedFactoryCalibration(conf_path)
    p = stereo_rectify(zed.rig(VGA))
    _camera_info(tmp_path / "left.yaml", p.K_left, p.D_left, p.R1, p.P1)
    _camera_info(tmp_path / "right.yaml", p.K_right, p.D_right, p.R2, p.P2)
    ros = load_calibration(tmp_path / "left.yaml", tmp_path / "right.yaml")(VGA.eye_size)
    reference = zed.rectifier(VGA.eye_size)
    assert ros.calibration.fx == pytest.approx(reference.calibration.fx)
    assert ros.calibration.baseline_m == pytest.approx(reference.calibration.baseline_m)
    left, right = ros.rectify(*vga_pair)
    expected_left, expected_right = reference.rectify(*vga_pair)
    assert np.mean(np.abs(left.astype(int) - expected_left)) < 0.5
    assert np.mean(np.abs(right.astype(int) - expected_right)) < 0.5
    with pytest.raises(InputError, match="calibrated for 672x376, frames are 1280x720"):
        load_calibration(tmp_path / "left.yaml", tmp_path / "right.yaml")((1280, 720))
    with pytest.raises(InputError, match="holds one eye"):
        load_calibration(tmp_path / "left.yaml")


def test_opencv_stereo_file(tmp_path: Path, conf_path: Path) -> None:
    zed = ZedFactoryCalibration(conf_path)
    rig = zed.rig(VGA)
    path = tmp_path / "stereo.yml"
    storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    storage.write("image_width", 672)
    storage.write("image_height", 376)
    for key, value in (("M1", rig.K_left), ("D1", rig.D_left.reshape(1, -1)), ("M2", rig.K_right),
                       ("D2", rig.D_right.reshape(1, -1)), ("R", rig.R),
                       ("T", rig.T_m.reshape(3, 1))):  # fmt: skip
        storage.write(key, value)
    storage.release()
    opencv = load_calibration(path)(VGA.eye_size)
    assert opencv.calibration == zed.rectifier(VGA.eye_size).calibration


def test_yaml_errors_name_file_and_key(tmp_path: Path) -> None:
    K = np.eye(3)
    _camera_info(tmp_path / "left.yaml", K, np.zeros(5), np.eye(3), np.zeros((3, 4)))
    text = (tmp_path / "left.yaml").read_text()
    (tmp_path / "right.yaml").write_text(text.replace("projection_matrix", "projection"))
    with pytest.raises(InputError, match=r"right.yaml: projection_matrix: key missing"):
        load_calibration(tmp_path / "left.yaml", tmp_path / "right.yaml")
    five = "cols: 5\n  data: [0.0, 0.0, 0.0, 0.0, 0.0]"
    (tmp_path / "right.yaml").write_text(text.replace(five, "cols: 3\n  data: [0.0, 0.0, 0.0]"))
    with pytest.raises(InputError, match=r"distortion_coefficients: expected 4, 5, 8"):
        load_calibration(tmp_path / "left.yaml", tmp_path / "right.yaml")
    (tmp_path / "right.yaml").write_text(text.replace("image_width: 672", "image_width: wide"))
    with pytest.raises(InputError, match=r"image_width: key missing or not an integer"):
        load_calibration(tmp_path / "left.yaml", tmp_path / "right.yaml")
    with pytest.raises(InputError, match="unknown calibration type"):
        (tmp_path / "c.ini").write_text("")
        load_calibration(tmp_path / "c.ini")
    with pytest.raises(InputError, match="calibration file not found"):
        load_calibration(tmp_path / "missing.conf")
