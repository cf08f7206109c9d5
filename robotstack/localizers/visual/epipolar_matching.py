"""Keypoint matching between two keyframes for triangulation (ORB-SLAM2's
``ORBmatcher::SearchForTriangulation``).

Only keypoints without a map point take part (``free1``, ``free2``). A pair is a candidate
when keypoint 2 lies within the epipolar band of keypoint 1: its distance (px) from the line
``F12ᵀ x1`` (:func:`.triangulation.fundamental_matrix`) at most ``sqrt(3.84)`` × the sigma
(``scale ** octave``) of keypoint 2's octave (chi-square, 1 dof, 95 %). Where neither keypoint
has a stereo match, keypoint 2 must also be more than ``10 sqrt(scale ** octave)`` px
from the epipole (a point near the epipole is seen along the baseline, without parallax).
Among the candidates each keypoint 1 takes its nearest in Hamming distance, within
``max_hamming`` and below ``ratio`` × the second nearest (ORB-SLAM2 restricts candidates by its
vocabulary's nodes and checks orientations; the features here carry neither, the ratio test
among the epipolar candidates stands in), and each keypoint 2 its nearest keypoint 1
(:func:`.matching.best_unique`).

Frames: ``T_map_cam`` maps the left camera's optical frame into the map. Units: pixels.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from robotstack.localizers.visual.frontend import hamming_rows
from robotstack.localizers.visual.geometry3d import invert_pose
from robotstack.localizers.visual.matching import HAMMING_LOW, best_unique, project
from robotstack.localizers.visual.triangulation import View, epipolar_lines, fundamental_matrix

#: Chi-square bound (1 dof, 95 %) of a keypoint's squared distance from its epipolar line.
CHI2_EPIPOLAR = 3.84


def search_for_triangulation(
    view1: View,
    free1: NDArray[np.bool_],
    view2: View,
    free2: NDArray[np.bool_],
    *,
    max_hamming: int = HAMMING_LOW,
    ratio: float = 0.8,
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Matches between the free keypoints of two keyframes under the epipolar constraint (see
    the module docstring): keypoint rows of keyframe 1 and of keyframe 2, row-aligned."""
    f1, f2 = view1.features, view2.features
    T_map_cam1, T_map_cam2 = view1.T_map_cam, view2.T_map_cam
    i1, i2 = np.flatnonzero(free1), np.flatnonzero(free2)
    if len(i1) == 0 or len(i2) == 0:
        empty = np.zeros(0, np.intp)
        return empty, empty
    lines = epipolar_lines(
        fundamental_matrix(T_map_cam1, T_map_cam2, f1.calibration, f2.calibration),
        f1.keypoints_px[i1],
    ).astype(np.float32)
    uv2 = f2.keypoints_px[i2]
    sigma = np.power(np.float32(f2.scale_factor), f2.octaves[i2].astype(np.float32))
    distance = lines[:, :2] @ uv2.T + lines[:, 2:]
    q, k = np.nonzero(np.abs(distance) <= np.float32(np.sqrt(CHI2_EPIPOLAR)) * sigma)
    epipole = project(invert_pose(T_map_cam2), T_map_cam1[None, :3, 3], f2.calibration)
    if epipole.depth_m[0] > 0.0:
        mono = ~np.isfinite(f1.right_x_px[i1[q]]) & ~np.isfinite(f2.right_x_px[i2[k]])
        near = np.sum((uv2[k] - epipole.uv_px[0]) ** 2, axis=1) < 100.0 * sigma[k]
        keep = ~(mono & near)
        q, k = q[keep], k[keep]
    distance_bits = hamming_rows(f1.descriptors[i1[q]], f2.descriptors[i2[k]])
    m = best_unique(
        q.astype(np.intp), k.astype(np.intp), distance_bits, max_hamming=max_hamming, ratio=ratio
    )
    return i1[m.rows], i2[m.keypoints]
