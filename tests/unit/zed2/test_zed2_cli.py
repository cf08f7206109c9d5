from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
from click.testing import CliRunner
from numpy.typing import NDArray

from robotstack.cli.zed2 import zed2
from robotstack.datasets.video import Recorder
from robotstack.drivers.zed2.rowcheck import match_rows
from robotstack.errors import RobotstackError

Pair = tuple[NDArray[np.uint8], NDArray[np.uint8]]


def _recording(tmp_path: Path, conf_path: Path, pair: Pair) -> Path:
    out = tmp_path / "run.mkv"
    recorder = Recorder(out, (1344, 376), 30)
    recorder.write(np.hstack(pair), sequence=1, stamp_ns=1, original_stamp_ns=None)
    recorder.close()
    shutil.copyfile(conf_path, tmp_path / "run.calib.conf")
    return out


def test_rectify_check_prints_the_row_error_and_writes_a_picture(
    tmp_path: Path, conf_path: Path, vga_pair: Pair
) -> None:
    video = _recording(tmp_path, conf_path, vga_pair)
    image = tmp_path / "check.png"
    result = CliRunner().invoke(
        zed2, ["rectify-check", f"video:{video}", "--image", str(image), "--json"]
    )
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert summary["frames"] == 1 and summary["matches"] > 200
    assert summary["p95_abs_dy_px"] < 0.5
    picture = cv2.imread(str(image))
    assert picture is not None and picture.shape == (376, 1344, 3)


def test_rectify_check_fails_above_the_threshold(
    tmp_path: Path, conf_path: Path, vga_pair: Pair
) -> None:
    video = _recording(tmp_path, conf_path, vga_pair)
    result = CliRunner().invoke(
        zed2, ["rectify-check", f"video:{video}", "--image", str(tmp_path / "c.png"),
               "--max-p95-px", "0.0001"],
    )  # fmt: skip
    assert isinstance(result.exception, RobotstackError)
    assert "rectification check failed" in str(result.exception)


def test_row_check_measures_a_known_vertical_shift(vga_pair: Pair) -> None:
    left = vga_pair[0]
    shifted = np.asarray(
        cv2.warpAffine(left, np.array([[1.0, 0, -6.0], [0, 1.0, 1.5]]), (672, 376)),
        dtype=np.uint8,
    )
    check = match_rows(left, shifted)
    assert len(check) > 100
    assert abs(float(np.median(check.dy_px)) - 1.5) < 0.05
    assert abs(float(np.median(check.disparity_px)) - 6.0) < 0.05
