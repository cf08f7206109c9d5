"""The sign proof: a pair rendered from a known calibration, parsed back from its factory file
and rectified, has matched features on the same row, and the right eye sits at +x."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray
from zed2_render import SAMPLE_BASELINE_MM, make_plane, render_pair

from robotstack.drivers.zed2.modes import MODES
from robotstack.drivers.zed2.rectify import Rectifier, stereo_rectify
from robotstack.drivers.zed2.rowcheck import match_rows
from robotstack.drivers.zed2.zed_conf import ZedFactoryCalibration
from robotstack.errors import InputError

Pair = tuple[NDArray[np.uint8], NDArray[np.uint8]]


def test_rectified_pair_is_row_aligned(conf_path: Path, vga_pair: Pair) -> None:
    calib = ZedFactoryCalibration(conf_path)
    rectifier = calib.rectifier(MODES["VGA"].eye_size)
    raw = match_rows(*vga_pair)
    assert len(raw) > 200
    assert raw.summary()["p95_abs_dy_px"] > 0.5  # the raw pair is not aligned: the check can fail
    check = match_rows(*rectifier.rectify(*vga_pair))
    summary = check.summary()
    assert len(check) > 200
    assert summary["p95_abs_dy_px"] < 0.5
    assert summary["median_abs_dy_px"] < 0.2
    assert summary["negative_disparity_share"] == 0.0


def test_projection_signs_and_baseline(conf_path: Path) -> None:
    calib = ZedFactoryCalibration(conf_path)
    projections = stereo_rectify(calib.rig(MODES["VGA"]))
    fx = projections.P1[0, 0]
    assert projections.P2[0, 3] < 0
    rectified = calib.rectifier(MODES["VGA"].eye_size).calibration
    assert projections.P2[0, 3] == pytest.approx(-fx * rectified.baseline_m)
    # |T| includes the small TY/TZ offsets.
    assert rectified.baseline_m == pytest.approx(SAMPLE_BASELINE_MM / 1000, abs=2e-4)
    assert rectified.P_right[0, 3] == pytest.approx(projections.P2[0, 3])
    assert (rectified.width, rectified.height) == (672, 376)


def test_wrong_rotation_sign_breaks_alignment(conf_path: Path, vga_pair: Pair) -> None:
    rig = ZedFactoryCalibration(conf_path).rig(MODES["VGA"])
    wrong = Rectifier.from_rig(replace(rig, R=rig.R.T))
    check = match_rows(*wrong.rectify(*vga_pair))
    assert check.summary()["p95_abs_dy_px"] > 0.5


def test_wrong_baseline_sign_is_refused(conf_path: Path) -> None:
    rig = ZedFactoryCalibration(conf_path).rig(MODES["VGA"])
    flipped = replace(rig, T_m=rig.T_m * np.array([-1.0, 1.0, 1.0]))
    with pytest.raises(InputError, match="baseline sign is wrong"):
        Rectifier.from_rig(flipped)


def test_maps_are_built_once_per_mode(conf_path: Path) -> None:
    calib = ZedFactoryCalibration(conf_path)
    first = calib.rectifier((672, 376))
    assert calib.rectifier((672, 376)) is first
    assert calib.rectifier((1280, 720)) is not first
    assert first._maps is not None
    map_x, map_y = first._maps[0]
    assert map_x.dtype == map_y.dtype == np.float32 and map_x.shape == (376, 672)
    with pytest.raises(InputError, match="no ZED mode has a 640x480 eye image"):
        calib.rectifier((640, 480))
    with pytest.raises(InputError, match="does not match the calibration"):
        first.rectify_left(np.zeros((720, 1280), np.uint8))


@pytest.mark.slow
def test_rectified_hd720_pair_is_row_aligned(conf_path: Path) -> None:
    calib = ZedFactoryCalibration(conf_path)
    pair = render_pair(calib.rig(MODES["HD720"]), make_plane(seed=2))
    check = match_rows(*calib.rectifier((1280, 720)).rectify(*pair))
    assert len(check) > 200
    assert check.summary()["p95_abs_dy_px"] < 0.5


def test_float_maps_rectify_like_fixed_point_maps(conf_path: Path, vga_pair: Pair) -> None:
    rig = ZedFactoryCalibration(conf_path).rig(MODES["VGA"])
    fixed_point = Rectifier.from_rig(rig, map_type=cv2.CV_16SC2)
    assert fixed_point._maps is not None
    assert fixed_point._maps[0][0].dtype == np.int16 and fixed_point._maps[0][0].shape[2] == 2
    fixed = fixed_point.rectify(*vga_pair)
    floating = Rectifier.from_rig(rig).rectify(*vga_pair)
    for a, b in zip(fixed, floating, strict=True):
        difference = np.abs(a.astype(int) - b)
        assert difference.mean() < 0.6  # fixed point interpolates at 1/32 px; a wrong map: ~30
        assert difference.max() <= 8
    with pytest.raises(ValueError, match="map_type"):
        Rectifier.from_rig(rig, map_type=cv2.CV_32FC2)


@pytest.mark.parametrize("map_type", [cv2.CV_32FC1, cv2.CV_16SC2])
def test_a_principal_point_far_outside_breaks_the_maps(conf_path: Path, map_type: int) -> None:
    rig = ZedFactoryCalibration(conf_path).rig(MODES["VGA"])
    K_right = rig.K_right.copy()
    K_right[0, 2] = -500.0  # a principal point left of the image, as a YAML file may hold
    # The shared rectified camera zooms until the left eye's map covers a small patch of its image.
    with pytest.raises(InputError, match=r"\(VGA\): the left eye's rectification map covers only"):
        Rectifier.from_rig(replace(rig, K_right=K_right), map_type=map_type)
    Rectifier.from_rig(rig, map_type=map_type)  # the sane rig passes either map type
