"""Fixtures for the ZED2 driver tests: a sample factory calibration and rendered raw pairs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray
from zed2_render import make_plane, render_pair, sample_conf_text

from robotstack.drivers.zed2.modes import MODES
from robotstack.drivers.zed2.zed_conf import ZedFactoryCalibration

PROJECT_ROOT = Path(__file__).resolve().parents[3]
KITTI_DIR = PROJECT_ROOT.parent / "shared" / "data" / "kitti-stereo-seq2"


@pytest.fixture(scope="session")
def conf_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A factory calibration file (TY/TZ without suffix) for the sample calibration."""
    path = tmp_path_factory.mktemp("calib") / "SN123456.conf"
    path.write_text(sample_conf_text(ty_suffix=False), encoding="utf-8")
    return path


@pytest.fixture(scope="session")
def vga_pair(conf_path: Path) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
    """A raw VGA pair rendered from the sample calibration."""
    rig = ZedFactoryCalibration(conf_path).rig(MODES["VGA"])
    return render_pair(rig, make_plane(seed=1))


@pytest.fixture
def kitti_dir() -> Path:
    """The shared KITTI sequence, or skip."""
    if not (KITTI_DIR / "calib.txt").is_file():
        pytest.skip(f"KITTI sample data not found at {KITTI_DIR}")
    return KITTI_DIR
