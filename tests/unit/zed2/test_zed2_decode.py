from __future__ import annotations

import cv2
import numpy as np
import pytest
from zed2_render import gray_to_yuyv

from robotstack.drivers.zed2.decode import split_side_by_side, to_bgr, to_gray
from robotstack.errors import InputError

W, H = 1344, 376


@pytest.fixture
def gray() -> np.ndarray:
    return np.random.default_rng(3).integers(0, 256, (H, W), dtype=np.uint8)


def test_yuyv_of_both_shapes_gives_the_y_samples(gray: np.ndarray) -> None:
    yuyv = gray_to_yuyv(gray, np.random.default_rng(4))
    assert yuyv.shape == (H, W, 2)
    for buffer in (yuyv, yuyv.reshape(1, -1), yuyv.reshape(-1), yuyv.reshape(H, W * 2)):
        out = to_gray(buffer, W, H)
        assert out.shape == (H, W) and out.dtype == np.uint8
        np.testing.assert_array_equal(out, gray)


def test_colour_from_yuyv_matches_opencv(gray: np.ndarray) -> None:
    yuyv = gray_to_yuyv(gray, np.random.default_rng(5))
    expected = cv2.cvtColor(yuyv, cv2.COLOR_YUV2BGR_YUYV)
    np.testing.assert_array_equal(to_bgr(yuyv.reshape(1, -1), W, H), expected)
    assert not np.array_equal(expected[..., 0], expected[..., 2])  # really colour


def test_bgr_and_gray_buffers(gray: np.ndarray) -> None:
    bgr = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    np.testing.assert_array_equal(to_gray(bgr, W, H), gray)
    np.testing.assert_array_equal(to_gray(gray, W, H), gray)
    np.testing.assert_array_equal(to_bgr(gray, W, H), bgr)


def test_buffer_of_the_wrong_size_is_named() -> None:
    with pytest.raises(InputError, match=r"shape \(1, 100\) is neither YUYV"):
        to_gray(np.zeros((1, 100), np.uint8), W, H)
    with pytest.raises(InputError, match="expected uint8"):
        to_gray(np.zeros((H, W), np.uint16), W, H)


def test_split_puts_the_left_eye_on_the_left(gray: np.ndarray) -> None:
    left, right = split_side_by_side(gray)
    assert left.shape == right.shape == (H, W // 2)
    np.testing.assert_array_equal(left, gray[:, : W // 2])
    np.testing.assert_array_equal(right, gray[:, W // 2 :])
    with pytest.raises(InputError, match="odd"):
        split_side_by_side(gray[:, :-1])
