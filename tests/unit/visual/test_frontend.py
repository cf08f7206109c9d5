"""Front end: ORB spread over the image, stereo matching with sub-pixel disparity, depth limit."""

from __future__ import annotations

import threading

import cv2
import numpy as np
import pytest

from robotstack.errors import ConfigError
from robotstack.localizers.visual.frontend import (
    FrontEnd,
    FrontEndConfig,
    hamming_rows,
    spread_over_grid,
)
from robotstack.stereo import StereoCalibration, StereoFrame

WIDTH, HEIGHT = 672, 376
CALIB = StereoCalibration(WIDTH, HEIGHT, 350.0, 350.0, 336.0, 188.0, 0.12)


def textured(seed: int = 1) -> np.ndarray:
    """A random blob texture with corners everywhere."""
    rng = np.random.default_rng(seed)
    noise = rng.random((HEIGHT, WIDTH)).astype(np.float32)
    image = cv2.GaussianBlur(noise, (0, 0), 2.0)
    image = (image - image.min()) / (image.max() - image.min())
    return np.asarray(image * 255, dtype=np.uint8)


def shifted_pair(disparity_px: float) -> StereoFrame:
    """A fronto-parallel plane: the right image is the left one moved left by the disparity."""
    left = textured()
    warp = np.array([[1.0, 0.0, -disparity_px], [0.0, 1.0, 0.0]])
    right = cv2.warpAffine(left, warp, (WIDTH, HEIGHT), flags=cv2.INTER_CUBIC)
    return StereoFrame(5, left, right, CALIB, 3)


def test_hamming_rows_counts_bits() -> None:
    a = np.zeros((2, 32), np.uint8)
    b = np.zeros((2, 32), np.uint8)
    b[0, 0] = 0b1011
    b[1] = 255
    assert hamming_rows(a, b).tolist() == [3, 256]


def test_spread_keeps_weak_cells() -> None:
    rng = np.random.default_rng(0)
    strong = rng.uniform(0, 100, (500, 2)).astype(np.float32)
    weak = rng.uniform(500, 600, (50, 2)).astype(np.float32)
    xy = np.vstack([strong, weak])
    response = np.r_[np.full(500, 10.0), np.full(50, 1.0)].astype(np.float32)
    kept = spread_over_grid(xy, response, cell_px=50, n_keep=100)
    assert len(kept) == 100
    # plain best-by-response would keep only the strong corner; the grid keeps the weak one too
    assert np.sum(kept >= 500) >= 10


def test_stereo_disparity_is_subpixel_accurate() -> None:
    disparity = 12.4
    features = FrontEnd().extract(shifted_pair(disparity))
    assert 0 < len(features) <= FrontEndConfig().n_features
    matched = np.isfinite(features.right_x_px)
    assert matched.mean() > 0.6
    measured = features.keypoints_px[matched, 0] - features.right_x_px[matched]
    assert abs(float(np.median(measured)) - disparity) < 0.15
    assert np.mean(np.abs(measured - disparity) < 0.5) > 0.9
    expected_depth = CALIB.fx * CALIB.baseline_m / disparity
    assert np.nanmedian(features.depth_m) == pytest.approx(expected_depth, rel=0.02)
    assert features.stamp_ns == 5 and features.sequence == 3
    assert features.descriptors.shape == (len(features), 32)


def test_keypoints_cover_the_image() -> None:
    features = FrontEnd().extract(shifted_pair(8.0))
    cells = np.floor(features.keypoints_px / 64).astype(int)
    occupied = len({(int(x), int(y)) for x, y in cells})
    assert occupied >= 0.8 * (WIDTH // 64) * (HEIGHT // 64)
    assert set(np.unique(features.octaves)) >= {0, 1, 2, 3}


def test_depth_limit_drops_depth_but_keeps_match() -> None:
    # 40 baselines of 0.12 m = 4.8 m; disparity 6 px is 7 m away
    features = FrontEnd().extract(shifted_pair(6.0))
    matched = np.isfinite(features.right_x_px)
    assert matched.sum() > 100
    assert not np.any(np.isfinite(features.depth_m))
    wider = FrontEnd(FrontEndConfig(depth_limit_baselines=80.0)).extract(shifted_pair(6.0))
    assert np.isfinite(wider.depth_m).sum() > 100


def test_unrelated_right_image_gives_few_stereo_matches() -> None:
    left = textured(1)
    right = textured(2)
    features = FrontEnd().extract(StereoFrame(0, left, right, CALIB, 0))
    assert np.isfinite(features.right_x_px).mean() < 0.1


def test_blank_image_gives_no_features() -> None:
    blank = np.full((HEIGHT, WIDTH), 128, np.uint8)
    features = FrontEnd().extract(StereoFrame(0, blank, blank, CALIB, 0))
    assert len(features) == 0
    assert features.descriptors.shape == (0, 32)


def test_config_is_checked() -> None:
    with pytest.raises(ConfigError, match="scale_factor"):
        FrontEndConfig(scale_factor=0.9)


def test_parallel_eyes_give_the_same_features() -> None:
    frame = shifted_pair(9.3)
    parallel = FrontEnd(FrontEndConfig(parallel_eyes=True))
    serial = FrontEnd(FrontEndConfig(parallel_eyes=False))
    a, b = parallel.extract(frame), serial.extract(frame)
    parallel.close()
    parallel.close()
    assert np.array_equal(a.keypoints_px, b.keypoints_px)
    assert np.array_equal(a.right_x_px, b.right_x_px, equal_nan=True)


def test_first_level_extracts_coarse_levels_in_full_resolution_pixels() -> None:
    disparity = 12.4
    frame = shifted_pair(disparity)
    full = FrontEnd(FrontEndConfig(parallel_eyes=False)).extract(frame)
    coarse = FrontEnd(FrontEndConfig(first_level=2, parallel_eyes=False)).extract(frame)
    assert set(np.unique(coarse.octaves)) == set(range(2, 8))
    # full-resolution pixels: the keypoints span the image, not its downscaled top-left part
    assert coarse.keypoints_px[:, 0].max() > 0.9 * WIDTH
    assert coarse.keypoints_px[:, 1].max() > 0.9 * HEIGHT
    matched = np.isfinite(coarse.right_x_px)
    assert matched.mean() > 0.6
    measured = coarse.keypoints_px[matched, 0] - coarse.right_x_px[matched]
    assert abs(float(np.median(measured)) - disparity) < 0.3
    # the same corner found at level 2 of both pyramids has the same descriptor, near enough
    level2 = full.octaves == 2
    near = np.hypot(*(full.keypoints_px[level2, None, :] - coarse.keypoints_px[None, :, :]).T)
    pairs = np.argwhere(near.T < 1.0)
    assert len(pairs) > 20
    distance = hamming_rows(full.descriptors[level2][pairs[:, 0]], coarse.descriptors[pairs[:, 1]])
    assert np.median(distance) < 40


def test_first_level_must_leave_a_level() -> None:
    with pytest.raises(ConfigError, match="first_level"):
        FrontEndConfig(n_levels=4, first_level=4)


def test_without_stereo_the_left_features_stay_and_nothing_has_depth() -> None:
    frame = shifted_pair(9.3)
    stereo = FrontEnd(FrontEndConfig(parallel_eyes=False)).extract(frame)
    mono = FrontEnd(FrontEndConfig(stereo=False)).extract(frame)
    assert np.array_equal(mono.keypoints_px, stereo.keypoints_px)
    assert np.array_equal(mono.descriptors, stereo.descriptors)
    assert np.isfinite(stereo.right_x_px).sum() > 100
    assert not np.any(np.isfinite(mono.right_x_px)) and not np.any(np.isfinite(mono.depth_m))


def test_stage_timer_counts_both_eyes_in_their_own_threads() -> None:
    local = threading.local()

    def ticks() -> int:  # a per-thread clock: one tick per reading
        local.now = getattr(local, "now", 0) + 1
        return int(local.now)

    for parallel in (False, True):
        front_end = FrontEnd(FrontEndConfig(parallel_eyes=parallel), stage_timer=ticks)
        front_end.extract(shifted_pair(9.3))
        front_end.close()
        # each eye: one reading before and one after, in the thread that ran it
        assert front_end.stage_ns == {"orb": 2, "stereo": 1}
