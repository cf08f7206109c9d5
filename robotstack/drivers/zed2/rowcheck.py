"""Measure how well a pair is rectified: the row offset ``dy`` of matched features.

Features are ORB keypoints in the left image matched to the right image (Hamming distance,
ratio test), each match refined to subpixel accuracy with pyramidal Lucas-Kanade started at the
ORB match and kept only if tracking back lands within ``fb_max_px`` of the left keypoint. In a
well rectified pair ``dy`` is zero up to noise and the disparity ``x_left - x_right`` is >= 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

Image = NDArray[np.uint8]
Points = NDArray[np.float32]


@dataclass(frozen=True)
class RowCheck:
    """Matched features: ``left`` and ``right`` (N, 2) pixel positions (x, y)."""

    left: Points
    right: Points

    @property
    def dy_px(self) -> NDArray[np.float64]:
        """Row offset right minus left of each match (px)."""
        return (self.right[:, 1] - self.left[:, 1]).astype(np.float64)

    @property
    def disparity_px(self) -> NDArray[np.float64]:
        """``x_left - x_right`` of each match (px)."""
        return (self.left[:, 0] - self.right[:, 0]).astype(np.float64)

    def __len__(self) -> int:
        return len(self.left)

    @staticmethod
    def concatenate(checks: list[RowCheck]) -> RowCheck:
        """The matches of several pairs together."""
        if not checks:
            empty = np.zeros((0, 2), dtype=np.float32)
            return RowCheck(empty, empty)
        return RowCheck(
            np.concatenate([c.left for c in checks]), np.concatenate([c.right for c in checks])
        )

    def summary(self) -> dict[str, float]:
        """``matches`` (count), ``median_abs_dy_px`` and ``p95_abs_dy_px`` of ``|dy|``,
        ``mean_dy_px``, ``negative_disparity_share`` (matches with ``x_left - x_right < -0.5`` px).
        """
        if not len(self):
            return {"matches": 0.0}
        abs_dy = np.abs(self.dy_px)
        return {
            "matches": float(len(self)),
            "median_abs_dy_px": float(np.median(abs_dy)),
            "p95_abs_dy_px": float(np.percentile(abs_dy, 95)),
            "mean_dy_px": float(np.mean(self.dy_px)),
            "negative_disparity_share": float(np.mean(self.disparity_px < -0.5)),
        }


def match_rows(
    left: Image,
    right: Image,
    *,
    max_features: int = 2000,
    ratio: float = 0.8,
    fb_max_px: float = 0.3,
) -> RowCheck:
    """Match features between a grayscale pair (see the module docstring)."""
    orb = cv2.ORB.create(nfeatures=max_features)
    kp_left, des_left = orb.detectAndCompute(left, None)
    kp_right, des_right = orb.detectAndCompute(right, None)
    empty = np.zeros((0, 2), dtype=np.float32)
    if des_left is None or des_right is None or len(kp_right) < 2:
        return RowCheck(empty, empty)
    matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
    pairs = matcher.knnMatch(des_left, des_right, k=2)
    good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < ratio * p[1].distance]
    if not good:
        return RowCheck(empty, empty)
    pts_left = np.array([kp_left[m.queryIdx].pt for m in good], dtype=np.float32)
    guess = np.array([kp_right[m.trainIdx].pt for m in good], dtype=np.float32)
    flags = cv2.OPTFLOW_USE_INITIAL_FLOW
    found, status, _ = cv2.calcOpticalFlowPyrLK(
        left, right, pts_left, guess.copy(), winSize=(15, 15), maxLevel=1, flags=flags
    )
    pts_right = np.asarray(found, dtype=np.float32)
    back, status_back, _ = cv2.calcOpticalFlowPyrLK(
        right, left, pts_right, pts_left.copy(), winSize=(15, 15), maxLevel=1, flags=flags
    )
    fb_error = np.linalg.norm(back - pts_left, axis=1)
    near_orb = np.linalg.norm(pts_right - guess, axis=1) < 2.0
    keep = (
        (np.ravel(status) == 1) & (np.ravel(status_back) == 1) & (fb_error < fb_max_px) & near_orb
    )
    return RowCheck(pts_left[keep], pts_right[keep].astype(np.float32))


def draw_row_check(left: Image, right: Image, check: RowCheck, *, line_every_px: int = 32) -> Image:
    """A side-by-side BGR picture: horizontal guide lines, matches coloured by ``|dy|`` (green
    below 0.5 px, yellow below 1.5 px, red above), and the figures as text."""
    canvas = cv2.cvtColor(np.hstack([left, right]), cv2.COLOR_GRAY2BGR)
    width = left.shape[1]
    for y in range(line_every_px // 2, canvas.shape[0], line_every_px):
        cv2.line(canvas, (0, y), (canvas.shape[1] - 1, y), (90, 90, 90), 1)
    for (xl, yl), (xr, yr), dy in zip(check.left, check.right, check.dy_px, strict=True):
        ady = abs(dy)
        color = (0, 200, 0) if ady < 0.5 else (0, 220, 220) if ady < 1.5 else (0, 0, 255)
        start = (round(float(xl)), round(float(yl)))
        end = (round(float(xr)) + width, round(float(yr)))
        cv2.circle(canvas, start, 2, color, -1)
        cv2.circle(canvas, end, 2, color, -1)
    summary = check.summary()
    text = (
        f"matches {int(summary['matches'])}  median |dy| {summary['median_abs_dy_px']:.3f} px  "
        f"p95 {summary['p95_abs_dy_px']:.3f} px"
        if len(check)
        else "no matches"
    )
    cv2.putText(canvas, text, (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (0, 0, 0), 4)
    cv2.putText(canvas, text, (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 1)
    return np.asarray(canvas, dtype=np.uint8)
