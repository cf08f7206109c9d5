from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from zed2_render import (
    SAMPLE_BASELINE_MM,
    SAMPLE_ROTATION,
    SAMPLE_TY_MM,
    SAMPLE_TZ_MM,
    sample_conf_text,
)

from robotstack.drivers.zed2.modes import MODES
from robotstack.drivers.zed2.zed_conf import ZedFactoryCalibration
from robotstack.errors import InputError


def _write(tmp_path: Path, text: str, name: str = "SN42.conf") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.parametrize("ty_suffix", [False, True])
def test_rig_follows_the_opencv_convention(tmp_path: Path, ty_suffix: bool) -> None:
    calib = ZedFactoryCalibration(_write(tmp_path, sample_conf_text(ty_suffix=ty_suffix)))
    assert calib.serial == "42"
    assert calib.resolutions() == ["2K", "FHD", "HD", "VGA"]
    rig = calib.rig(MODES["HD720"])
    assert rig.eye_size == (1280, 720)
    np.testing.assert_allclose(
        rig.T_m, np.array([-SAMPLE_BASELINE_MM, SAMPLE_TY_MM, SAMPLE_TZ_MM]) / 1000
    )
    expected_r, _ = cv2.Rodrigues(
        np.array([SAMPLE_ROTATION["RX"], SAMPLE_ROTATION["CV"], SAMPLE_ROTATION["RZ"]])
    )
    np.testing.assert_allclose(rig.R, expected_r)
    assert rig.K_left[0, 0] == 533.0 and rig.K_right[0, 0] == pytest.approx(533.75)
    np.testing.assert_allclose(rig.D_left[:2], [-0.0421, 0.0113])


def test_suffixed_ty_wins_over_the_bare_key(tmp_path: Path) -> None:
    text = sample_conf_text(ty_suffix=True) + "\n"
    text = text.replace("[STEREO]\n", "[STEREO]\nTY=9.0\n")
    rig = ZedFactoryCalibration(_write(tmp_path, text)).rig(MODES["VGA"])
    assert rig.T_m[1] == pytest.approx(SAMPLE_TY_MM / 1000)


def test_missing_resolution_names_file_and_section(tmp_path: Path) -> None:
    path = _write(tmp_path, sample_conf_text(ty_suffix=False, resolutions=("HD", "VGA")))
    calib = ZedFactoryCalibration(path)
    assert calib.resolutions() == ["HD", "VGA"]
    with pytest.raises(InputError) as info:
        calib.rig(MODES["HD2K"])
    assert str(path) in str(info.value) and "[LEFT_CAM_2K]" in str(info.value)
    assert "section missing" in str(info.value)


@pytest.mark.parametrize(
    ("edit", "where", "message"),
    [
        (("fy=533.25\n", ""), "[LEFT_CAM_HD]: fy", "key missing"),
        (("RX_HD=", "RX_XX="), "[STEREO]: RX_HD", "key missing"),
        (("Baseline=119.9", "Baseline=abc"), "[STEREO]: Baseline", "not a number: 'abc'"),
        (("Baseline=119.9", "Baseline=-119.9"), "[STEREO]: Baseline", "must be > 0, got -119.9"),
        (("TY=0.42", "TY=nan"), "[STEREO]: TY", "must be finite, got nan"),
        (("Baseline=119.9", "Base=119.9"), "[STEREO]: Baseline", "key missing"),
    ],
)
def test_bad_values_name_file_section_and_key(
    tmp_path: Path, edit: tuple[str, str], where: str, message: str
) -> None:
    text = sample_conf_text(ty_suffix=False)
    assert edit[0] in text
    path = _write(tmp_path, text.replace(edit[0], edit[1], 1))
    with pytest.raises(InputError) as info:
        ZedFactoryCalibration(path).rig(MODES["HD720"])
    assert f"{path} {where}" in str(info.value)
    assert message in str(info.value)


def test_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="cannot read calibration"):
        ZedFactoryCalibration(tmp_path / "SN1.conf")
    bad = _write(tmp_path, "fx=1\n")
    with pytest.raises(InputError, match="not a valid INI file"):
        ZedFactoryCalibration(bad)
    dup = _write(tmp_path, "[STEREO]\nBaseline=1\nBaseline=2\n", "SN2.conf")
    with pytest.raises(InputError, match="not a valid INI file"):
        ZedFactoryCalibration(dup)


def _edit_vga(text: str, key: str, value: str) -> str:
    """``text`` with ``key`` of ``[LEFT_CAM_VGA]`` set to ``value``."""
    head, section = text.split("[LEFT_CAM_VGA]\n", 1)
    body, rest = section.split("\n\n", 1)
    lines = [f"{key}={value}" if line.startswith(f"{key}=") else line for line in body.split("\n")]
    assert lines != body.split("\n")
    return head + "[LEFT_CAM_VGA]\n" + "\n".join(lines) + "\n\n" + rest


@pytest.mark.parametrize(("key", "value"), [("cx", "-500"), ("cx", "5000"), ("cy", "-50")])
def test_a_principal_point_outside_the_image_names_the_key(
    tmp_path: Path, key: str, value: str
) -> None:
    path = _write(tmp_path, _edit_vga(sample_conf_text(ty_suffix=False), key, value))
    calib = ZedFactoryCalibration(path)
    with pytest.raises(InputError) as info:
        calib.rectifier(MODES["VGA"].eye_size)
    assert f"{path} [LEFT_CAM_VGA]: {key}: {float(value)} px is outside the 672x376 image" in str(
        info.value
    )
    calib.rectifier(MODES["HD720"].eye_size)  # the other resolutions are still usable


@pytest.mark.parametrize(
    ("key", "value", "problem"),
    [
        ("k1", "1000000", "covers only"),  # zooms onto a few raw pixels
        ("k1", "5", "covers only"),
        ("k3", "1000", "covers only"),
        ("k1", "-1000000", "folds over itself"),
        ("k1", "-0.5", "folds over itself"),
    ],
)
def test_absurd_distortion_is_refused_when_the_maps_are_built(
    tmp_path: Path, key: str, value: str, problem: str
) -> None:
    path = _write(tmp_path, _edit_vga(sample_conf_text(ty_suffix=False), key, value))
    with pytest.raises(InputError) as info:
        ZedFactoryCalibration(path).rectifier(MODES["VGA"].eye_size)
    message = str(info.value)
    assert message.startswith(f"{path} (VGA): the left eye's rectification map {problem}")
    assert "check its intrinsics and distortion" in message


def test_values_that_overflow_rectification_name_the_file(tmp_path: Path) -> None:
    text = _edit_vga(sample_conf_text(ty_suffix=False), "fx", "1e308")
    path = _write(tmp_path, text.replace("Baseline=119.9", "Baseline=1e308"))
    with pytest.raises(InputError) as info:
        ZedFactoryCalibration(path).rectifier(MODES["VGA"].eye_size)
    assert str(info.value).startswith(f"{path} (VGA): rectified baseline_m: must be finite")
