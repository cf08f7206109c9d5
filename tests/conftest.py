"""Shared fixtures: the real data folder and a manual clock."""

from __future__ import annotations

from pathlib import Path

import pytest

from robotstack.clock import ManualClock
from robotstack.runtime.blas import single_threaded_blas

single_threaded_blas()  # as the CLI and the runtime's workers run

PROJECT_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = PROJECT_ROOT.parent / "shared" / "data"
KITTI_DIR = SHARED_DATA / "kitti-stereo-seq2"


@pytest.fixture
def kitti_dir() -> Path:
    """The 51-frame KITTI excerpt; skips where ``../shared/data`` is absent (a user's clone)."""
    if not (KITTI_DIR / "calib.txt").is_file():
        pytest.skip(f"real KITTI data not found at {KITTI_DIR} (only present on project machines)")
    return KITTI_DIR


@pytest.fixture
def clock() -> ManualClock:
    """A manual clock starting at 1 s."""
    return ManualClock(1_000_000_000)
