"""Factory files of the older ZED cameras: missing terms taken as zero with a warning."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from zed2_render import SAMPLE_BASELINE_MM, sample_conf_text

from robotstack.drivers.zed2.modes import MODES
from robotstack.drivers.zed2.rectify import StereoRig
from robotstack.drivers.zed2.zed_conf import CalibrationWarning, ZedFactoryCalibration


def _without(text: str, *keys: str) -> str:
    """``text`` without any line setting one of ``keys`` (``k3`` removes ``k3=...``)."""
    pattern = re.compile(rf"^({'|'.join(keys)})=.*\n", re.MULTILINE)
    return pattern.sub("", text)


def _rig(tmp_path: Path, text: str) -> tuple[ZedFactoryCalibration, StereoRig]:
    path = tmp_path / "SN1000.conf"
    path.write_text(text, encoding="utf-8")
    calib = ZedFactoryCalibration(path)
    return calib, calib.rig(MODES["HD720"])


def test_current_layout_reads_without_warning(tmp_path: Path) -> None:
    calib, _ = _rig(tmp_path, sample_conf_text(ty_suffix=True))
    assert calib.warnings == []


def test_zed_mini_layout_without_k3(tmp_path: Path) -> None:
    with pytest.warns(CalibrationWarning, match=r"\[LEFT_CAM_HD\] k3, \[RIGHT_CAM_HD\] k3"):
        calib, rig = _rig(tmp_path, _without(sample_conf_text(ty_suffix=True), "k3"))
    assert rig.D_left[4] == 0.0 and rig.D_right[4] == 0.0
    assert rig.D_left[0] != 0.0
    assert len(calib.warnings) == 1 and "(HD)" in calib.warnings[0]


def test_original_zed_layout_without_k3_p1_p2_ty_tz(tmp_path: Path) -> None:
    text = _without(sample_conf_text(ty_suffix=False), "k3", "p1", "p2", "TY", "TZ")
    text = text.replace("Baseline=", "BaseLine=")
    with pytest.warns(CalibrationWarning) as record:
        calib, rig = _rig(tmp_path, text)
    message = str(record[0].message)
    for key in ("[LEFT_CAM_HD] p1", "[RIGHT_CAM_HD] p2", "[LEFT_CAM_HD] k3"):
        assert key in message
    assert "[STEREO] TY_HD/TY" in message and "[STEREO] TZ_HD/TZ" in message
    np.testing.assert_allclose(rig.T_m, [-SAMPLE_BASELINE_MM / 1000, 0.0, 0.0])
    assert list(rig.D_left[2:]) == [0.0, 0.0, 0.0]
    with pytest.warns(CalibrationWarning):
        calib.rectifier(MODES["HD720"].eye_size)  # rectifies like any other file


def test_baseline_spelling_is_case_insensitive(tmp_path: Path) -> None:
    text = sample_conf_text(ty_suffix=True).replace("Baseline=", "BaseLine=")
    calib, rig = _rig(tmp_path, text)
    assert rig.T_m[0] == pytest.approx(-SAMPLE_BASELINE_MM / 1000)
    assert calib.warnings == []
