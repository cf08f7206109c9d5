"""The visual front end: ORB features of a rectified stereo pair, stereo-matched, with depth.

Runs once per frame and is shared by every map's localizer (see :mod:`.plugin`). The recipe
follows ORB-SLAM2:

- ORB (``cv2.ORB``) over an 8-level pyramid with scale factor 1.2, many candidates detected with a
  low FAST threshold, then spread over the image by keeping the strongest few per grid cell;
- stereo matching of every left keypoint against the right keypoints of the same row band
  (± 2 px × the octave's scale), octave within ±1, disparity in ``(0, fx]``, Hamming distance
  below a threshold and clearly better than the best match elsewhere on the row (ratio test);
- sub-pixel refinement of each match by a sum-of-absolute-differences search of an 11x11 patch
  on the keypoint's pyramid level (±5 px along the row) and a parabola through the three best
  costs, outliers above 2.1 × the median cost dropped;
- depth ``Z = fx * baseline_m / disparity``; points farther than
  ``depth_limit_baselines * baseline_m`` (ORB-SLAM2's ThDepth, 40 baselines by default) keep their
  right-image match but get no depth (their triangulation is too uncertain).

Pixel coordinates: x right, y down, left image, of the full-resolution image.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from robotstack.drivers.zed2.frames import StereoFrame
from robotstack.errors import ConfigError
from robotstack.localizers.visual.model import StereoFeatures

#: Bytes of one ORB descriptor.
DESCRIPTOR_BYTES = 32


@dataclass(frozen=True)
class FrontEndConfig:
    """Settings of the front end.

    - ``n_features``: keypoints kept per frame (ORB-SLAM2 uses 1000-2000).
    - ``scale_factor``/``n_levels``: ORB pyramid.
    - ``fast_threshold``: FAST threshold of the candidate detection (low, so that weak texture
      still yields candidates; the grid then keeps the strongest per cell).
    - ``grid_cell_px``: cell size (full-resolution px) of the spreading grid.
    - ``candidate_factor``: candidates detected per kept keypoint.
    - ``stereo_max_hamming``: largest Hamming distance of a stereo match (of 256 bits).
    - ``stereo_ratio``: best / second-best distance along the row must be below this.
    - ``depth_limit_baselines``: depth limit in baselines (ORB-SLAM2 ThDepth).
    """

    n_features: int = 1500
    scale_factor: float = 1.2
    n_levels: int = 8
    fast_threshold: int = 12
    grid_cell_px: int = 32
    candidate_factor: float = 2.0
    stereo_max_hamming: int = 75
    stereo_ratio: float = 0.9
    depth_limit_baselines: float = 40.0

    def __post_init__(self) -> None:
        checks = {
            "n_features": self.n_features >= 50,
            "scale_factor": 1.0 < self.scale_factor <= 2.0,
            "n_levels": 1 <= self.n_levels <= 16,
            "fast_threshold": 1 <= self.fast_threshold <= 100,
            "grid_cell_px": 8 <= self.grid_cell_px <= 512,
            "candidate_factor": self.candidate_factor >= 1.0,
            "stereo_max_hamming": 0 < self.stereo_max_hamming <= 256,
            "stereo_ratio": 0.0 < self.stereo_ratio <= 1.0,
            "depth_limit_baselines": self.depth_limit_baselines > 0.0,
        }
        for name, ok in checks.items():
            if not ok:
                raise ConfigError(f"out of range: {getattr(self, name)!r}", field=name)


def hamming_rows(a: NDArray[np.uint8], b: NDArray[np.uint8]) -> NDArray[np.int32]:
    """Row-wise Hamming distance (bits) of two (N, 32) uint8 descriptor arrays."""
    xa = np.ascontiguousarray(a).view(np.uint64)
    xb = np.ascontiguousarray(b).view(np.uint64)
    counts: NDArray[np.int32] = np.bitwise_count(xa ^ xb).sum(axis=1, dtype=np.int32)
    return counts


def spread_over_grid(
    xy: NDArray[np.float32], response: NDArray[np.float32], *, cell_px: int, n_keep: int
) -> NDArray[np.intp]:
    """Indices of at most ``n_keep`` keypoints spread over a grid of ``cell_px`` cells.

    Every occupied cell first keeps its strongest ``ceil(n_keep / cells)`` keypoints (by
    ``response``); if that is more than ``n_keep`` in all, the strongest of those survive, if it
    is fewer, the strongest of the rest fill up to ``n_keep``.
    """
    if len(xy) == 0:
        return np.zeros(0, dtype=np.intp)
    cells = np.floor(xy / cell_px).astype(np.int64)
    cell_id = cells[:, 1] * 100_000 + cells[:, 0]
    n_cells = len(np.unique(cell_id))
    per_cell = max(1, -(-n_keep // n_cells))
    order = np.lexsort((-response, cell_id))
    sorted_cells = cell_id[order]
    first = np.searchsorted(sorted_cells, sorted_cells, side="left")
    rank = np.arange(len(order)) - first
    first_pick = rank < per_cell
    kept = order[first_pick]
    if len(kept) > n_keep:
        kept = kept[np.argsort(-response[kept], kind="stable")[:n_keep]]
    elif len(kept) < n_keep:
        rest = order[~first_pick]
        fill = rest[np.argsort(-response[rest], kind="stable")[: n_keep - len(kept)]]
        kept = np.concatenate([kept, fill])
    return np.sort(kept)


@dataclass(frozen=True)
class _Orb:
    xy: NDArray[np.float32]
    octave: NDArray[np.int8]
    descriptors: NDArray[np.uint8]


class FrontEnd:
    """ORB extraction and stereo matching: ``extract(frame) -> StereoFeatures``.

    Holds only the OpenCV detector; no per-frame state, so one instance may serve every map.
    """

    def __init__(self, config: FrontEndConfig | None = None) -> None:
        self.config = config or FrontEndConfig()
        c = self.config
        self._orb = cv2.ORB.create(
            nfeatures=int(c.n_features * c.candidate_factor),
            scaleFactor=c.scale_factor,
            nlevels=c.n_levels,
            edgeThreshold=19,
            patchSize=31,
            fastThreshold=c.fast_threshold,
        )
        self._scales = c.scale_factor ** np.arange(c.n_levels, dtype=np.float64)

    def _detect(self, image: NDArray[np.uint8], n_keep: int) -> _Orb:
        keypoints = self._orb.detect(image, None)
        if keypoints:
            xy = np.asarray(cv2.KeyPoint.convert(keypoints), dtype=np.float32)
            response = np.array([k.response for k in keypoints], dtype=np.float32)
            chosen = spread_over_grid(xy, response, cell_px=self.config.grid_cell_px, n_keep=n_keep)
            keypoints = [keypoints[i] for i in chosen]
        keypoints, descriptors = self._orb.compute(image, keypoints)
        if descriptors is None or len(keypoints) == 0:
            return _Orb(
                np.zeros((0, 2), np.float32),
                np.zeros(0, np.int8),
                np.zeros((0, DESCRIPTOR_BYTES), np.uint8),
            )
        return _Orb(
            np.asarray(cv2.KeyPoint.convert(keypoints), dtype=np.float32),
            np.array([k.octave for k in keypoints], dtype=np.int8),
            np.ascontiguousarray(descriptors, dtype=np.uint8),
        )

    def extract(self, frame: StereoFrame) -> StereoFeatures:
        """Features of one rectified stereo frame (see the module docstring)."""
        left = self._detect(frame.left, self.config.n_features)
        right = self._detect(frame.right, self.config.n_features)
        right_x = self._match_stereo(frame, left, right)
        calib = frame.calibration
        disparity = left.xy[:, 0] - right_x
        with np.errstate(invalid="ignore", divide="ignore"):
            depth = (calib.fx * calib.baseline_m / disparity).astype(np.float32)
        max_depth_m = self.config.depth_limit_baselines * calib.baseline_m
        depth[~(depth <= max_depth_m)] = np.nan
        return StereoFeatures(
            stamp_ns=frame.stamp_ns,
            sequence=frame.sequence,
            calibration=calib,
            keypoints_px=left.xy,
            octaves=left.octave,
            descriptors=left.descriptors,
            right_x_px=right_x,
            depth_m=depth,
            scale_factor=self.config.scale_factor,
        )

    def _match_stereo(self, frame: StereoFrame, left: _Orb, right: _Orb) -> NDArray[np.float32]:
        """Sub-pixel right-image x of each left keypoint, NaN where no reliable match."""
        n_left = len(left.xy)
        result = np.full(n_left, np.nan, dtype=np.float32)
        if n_left == 0 or len(right.xy) == 0:
            return result
        li, ri = self._row_band_pairs(left, right, frame.calibration.fx)
        if len(li) == 0:
            return result
        dist = hamming_rows(left.descriptors[li], right.descriptors[ri])
        best_l, best_r, best_d = _best_with_ratio(
            li,
            ri,
            dist,
            right_x=right.xy[:, 0],
            scale=self._scales[left.octave[li]],
            ratio=self.config.stereo_ratio,
        )
        good = best_d <= self.config.stereo_max_hamming
        best_l, best_r = best_l[good], best_r[good]
        refined, ok = self._refine_subpixel(frame, left, right, best_l, best_r)
        disparity = left.xy[best_l, 0] - refined
        ok &= (disparity > 0.0) & (disparity <= frame.calibration.fx)
        result[best_l[ok]] = refined[ok]
        return result

    def _row_band_pairs(
        self, left: _Orb, right: _Orb, max_disparity_px: float
    ) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """Candidate (left, right) index pairs: same row band, octave ±1, disparity in range."""
        order = np.argsort(right.xy[:, 1], kind="stable")
        right_y = right.xy[order, 1]
        band = 2.0 * self._scales[left.octave]
        lo = np.searchsorted(right_y, left.xy[:, 1] - band, side="left")
        hi = np.searchsorted(right_y, left.xy[:, 1] + band, side="right")
        counts = hi - lo
        li = np.repeat(np.arange(len(left.xy)), counts)
        starts = np.repeat(lo - np.cumsum(counts) + counts, counts)
        ri = order[np.arange(len(li)) + starts]
        dx = left.xy[li, 0] - right.xy[ri, 0]
        keep = (
            (dx >= 0.0)
            & (dx <= max_disparity_px)
            & (np.abs(left.octave[li].astype(np.int16) - right.octave[ri]) <= 1)
        )
        return li[keep], ri[keep]

    def _refine_subpixel(
        self,
        frame: StereoFrame,
        left: _Orb,
        right: _Orb,
        li: NDArray[np.intp],
        ri: NDArray[np.intp],
    ) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
        """SAD patch search along the row on each keypoint's pyramid level, parabola fit."""
        w, search = 5, 5
        refined = np.full(len(li), np.nan, dtype=np.float32)
        ok = np.zeros(len(li), dtype=bool)
        costs_all = np.full(len(li), np.inf)
        octaves = left.octave[li]
        height, width = frame.left.shape
        offsets = np.arange(-w, w + 1)
        shifts = np.arange(-search, search + 1)
        for octave in np.unique(octaves):
            sel = np.flatnonzero(octaves == octave)
            scale = float(self._scales[octave])
            size = (round(width / scale), round(height / scale))
            img_l = cv2.resize(frame.left, size, interpolation=cv2.INTER_LINEAR)
            img_r = cv2.resize(frame.right, size, interpolation=cv2.INTER_LINEAR)
            ul = np.rint(left.xy[li[sel], 0] / scale).astype(np.int64)
            vl = np.rint(left.xy[li[sel], 1] / scale).astype(np.int64)
            ur = np.rint(right.xy[ri[sel], 0] / scale).astype(np.int64)
            inside = (
                (vl - w >= 0)
                & (vl + w < size[1])
                & (ul - w >= 0)
                & (ul + w < size[0])
                & (ur - w - search >= 0)
                & (ur + w + search < size[0])
            )
            sel, ul, vl, ur = sel[inside], ul[inside], vl[inside], ur[inside]
            if len(sel) == 0:
                continue
            rows = vl[:, None, None] + offsets[None, :, None]
            patch_l = img_l[rows, ul[:, None, None] + offsets[None, None, :]].astype(np.int16)
            patch_l -= patch_l[:, w : w + 1, w : w + 1]
            cols_r = (
                ur[:, None, None, None] + shifts[None, :, None, None] + offsets[None, None, None, :]
            )
            patch_r = img_r[rows[:, None, :, :], cols_r].astype(np.int16)
            patch_r -= patch_r[:, :, w : w + 1, w : w + 1]
            sad = np.abs(patch_r - patch_l[:, None]).sum(axis=(2, 3), dtype=np.float64)
            best = np.argmin(sad, axis=1)
            interior = (best > 0) & (best < len(shifts) - 1)
            idx = np.arange(len(sel))
            b = np.clip(best, 1, len(shifts) - 2)
            d1, d2, d3 = sad[idx, b - 1], sad[idx, b], sad[idx, b + 1]
            denom = 2.0 * (d1 + d3 - 2.0 * d2)
            with np.errstate(invalid="ignore", divide="ignore"):
                delta = np.where(denom > 0, (d1 - d3) / denom, np.nan)
            good = interior & (np.abs(delta) < 1.0)
            refined[sel] = (scale * (ur + shifts[best] + delta)).astype(np.float32)
            ok[sel] = good
            costs_all[sel] = sad[idx, best]
        if np.any(ok):
            ok &= costs_all <= 2.1 * float(np.median(costs_all[ok]))
        return refined, ok


def _best_with_ratio(
    li: NDArray[np.intp],
    ri: NDArray[np.intp],
    dist: NDArray[np.int32],
    *,
    right_x: NDArray[np.float32],
    scale: NDArray[np.float64],
    ratio: float,
) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.int32]]:
    """Best right candidate of each left keypoint passing the ratio test.

    The competitor is the best candidate more than 3 px × scale away along the row (a keypoint
    detected twice at neighbouring octaves is the same point, not a rival).
    """
    order = np.lexsort((dist, li))
    li, ri, dist, scale = li[order], ri[order], dist[order], scale[order]
    starts = np.flatnonzero(np.r_[True, li[1:] != li[:-1]])
    group = np.cumsum(np.r_[True, li[1:] != li[:-1]]) - 1
    best_x = right_x[ri[starts]][group]
    rival = np.abs(right_x[ri] - best_x) > 3.0 * scale
    rival_dist = np.where(rival, dist, np.iinfo(np.int32).max)
    second = np.minimum.reduceat(rival_dist, starts)
    best_d = dist[starts]
    passed = best_d < ratio * second
    return li[starts][passed], ri[starts][passed], best_d[passed]
