"""The visual front end: ORB features of a rectified stereo pair, stereo-matched, with depth.

Runs once per frame and is shared by every map's localizer (see :mod:`.plugin`). The recipe
follows ORB-SLAM2:

- ORB (``cv2.ORB``) over an 8-level pyramid with scale factor 1.2, many candidates detected with a
  low FAST threshold, then spread over the image by keeping the strongest few per grid cell;
- stereo matching of every left keypoint against the right keypoints of the same row band
  (± 2 px × the octave's scale), octave within ±1, disparity in ``(0, fx]``, Hamming distance
  below a threshold and clearly better than the best match elsewhere on the row (ratio test);
- sub-pixel refinement of each match by a sum-of-absolute-differences search of a 9x9 patch
  on the keypoint's pyramid level (±5 px along the row) and a parabola through the three best
  costs, outliers above 2.1 × the median cost dropped;
- depth ``Z = fx * baseline_m / disparity``; points farther than
  ``depth_limit_baselines * baseline_m`` (ORB-SLAM2's ThDepth, 40 baselines by default) keep their
  right-image match but get no depth (their triangulation is too uncertain).

Pixel coordinates: x right, y down, left image, of the full-resolution image.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from robotstack.errors import ConfigError
from robotstack.localizers.visual.model import StereoFeatures
from robotstack.localizers.visual.runs import expand_runs
from robotstack.ranges import POSITIVE, Range, check_fields
from robotstack.stereo import StereoFrame

#: Bytes of one ORB descriptor.
DESCRIPTOR_BYTES = 32


#: The range of each numeric field.
_RANGES = {
    "n_features": Range(50, integer=True),
    "scale_factor": Range(1.0, 2.0, low_open=True),
    "n_levels": Range(1, 16, integer=True),
    "first_level": Range(0, 15, integer=True),
    "fast_threshold": Range(1, 100, integer=True),
    "grid_cell_px": Range(8, 512, integer=True),
    "candidate_factor": Range(1.0),
    "stereo_max_hamming": Range(0, 256, low_open=True, integer=True),
    "stereo_ratio": Range(0.0, 1.0, low_open=True),
    "depth_limit_baselines": POSITIVE,
}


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
    - ``parallel_eyes``: extract the right image's ORB in a worker thread while the caller's
      thread does the left one (OpenCV releases the GIL: two cores, less latency).
    - ``first_level``: the finest pyramid level extracted (0: the full image). Above 0 the
      ORB runs on the image downscaled by ``scale_factor ** first_level`` with the levels
      ``first_level .. n_levels - 1`` only, keypoints numbered with their octave in the full
      pyramid and placed in full-resolution pixels, so they match maps built at full resolution
      (cheaper, coarser: a tracking option, see docs/visual-map.md).
    - ``stereo``: extract and match the right image. Without it no keypoint has a right-image
      match or a depth (localization in a map is then monocular PnP against the map's points;
      building a map needs stereo).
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
    parallel_eyes: bool = True
    first_level: int = 0
    stereo: bool = True

    def __post_init__(self) -> None:
        check_fields(self, _RANGES)
        if self.first_level >= self.n_levels:
            raise ConfigError(
                f"must be below n_levels ({self.n_levels}), got {self.first_level}",
                field="first_level",
            )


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


_NO_ORB = _Orb(
    np.zeros((0, 2), np.float32), np.zeros(0, np.int8), np.zeros((0, DESCRIPTOR_BYTES), np.uint8)
)


class FrontEnd:
    """ORB extraction and stereo matching: ``extract(frame) -> StereoFeatures``.

    Holds only the OpenCV detector; no per-frame state, so one instance may serve every map.
    ``stage_timer``, when given (e.g. ``time.thread_time_ns`` in a benchmark), accumulates the
    time of the stages ``orb`` and ``stereo`` into :attr:`stage_ns` (ns); each eye's ORB is
    timed in the thread that ran it, so with a thread CPU clock ``orb`` is the CPU of both eyes
    also with ``parallel_eyes``. The front end itself reads no clock. With ``parallel_eyes`` it
    owns a worker thread: :meth:`close` stops it.
    """

    def __init__(
        self, config: FrontEndConfig | None = None, *, stage_timer: Callable[[], int] | None = None
    ) -> None:
        self.config = config or FrontEndConfig()
        self._timer = stage_timer
        self.stage_ns: dict[str, int] = {}
        c = self.config
        # one detector per eye: an OpenCV algorithm object is not shared between threads
        self._orb_left, self._orb_right = (
            cv2.ORB.create(
                nfeatures=int(c.n_features * c.candidate_factor),
                scaleFactor=c.scale_factor,
                nlevels=c.n_levels - c.first_level,
                edgeThreshold=19,
                patchSize=31,
                fastThreshold=c.fast_threshold,
            )
            for _ in range(2)
        )
        self._pool = ThreadPoolExecutor(max_workers=1) if c.parallel_eyes and c.stereo else None
        self._scales = c.scale_factor ** np.arange(c.n_levels, dtype=np.float64)

    def close(self) -> None:
        """Stop the worker thread (if any). Safe to call twice."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def _detect(self, orb: cv2.ORB, image: NDArray[np.uint8], n_keep: int) -> tuple[_Orb, int]:
        """One eye's ORB, spread over the grid, and the timer's ns it took (0 without a timer).

        One ``detectAndCompute`` builds the pyramid once; descriptors of the candidates the grid
        drops are computed too but cost less than a second pyramid (``detect`` then ``compute``
        of the kept ones gives the same keypoints and descriptors, bit for bit).
        """
        start = self._timer() if self._timer else 0
        first = self.config.first_level
        if first:
            height, width = image.shape
            size = (round(width / self._scales[first]), round(height / self._scales[first]))
            image = np.asarray(cv2.resize(image, size, interpolation=cv2.INTER_LINEAR), np.uint8)
        keypoints, descriptors = orb.detectAndCompute(image, None)
        if descriptors is None or len(keypoints) == 0:
            return _NO_ORB, (self._timer() - start if self._timer else 0)
        xy = np.asarray(cv2.KeyPoint.convert(keypoints), dtype=np.float32)
        response = np.array([k.response for k in keypoints], dtype=np.float32)
        octave = np.array([k.octave for k in keypoints], dtype=np.int8)
        if first:  # back to full-resolution pixels and full-pyramid octaves
            xy = (xy * np.float32(self._scales[first])).astype(np.float32)
            octave += np.int8(first)
        chosen = spread_over_grid(xy, response, cell_px=self.config.grid_cell_px, n_keep=n_keep)
        result = _Orb(xy[chosen], octave[chosen], np.ascontiguousarray(descriptors[chosen]))
        return result, (self._timer() - start if self._timer else 0)

    def extract(self, frame: StereoFrame) -> StereoFeatures:
        """Features of one rectified stereo frame (see the module docstring)."""
        n = self.config.n_features
        if not self.config.stereo:
            left, left_ns = self._detect(self._orb_left, frame.left, n)
            right, right_ns = _NO_ORB, 0
        elif self._pool is not None:
            pending = self._pool.submit(self._detect, self._orb_right, frame.right, n)
            left, left_ns = self._detect(self._orb_left, frame.left, n)
            right, right_ns = pending.result()
        else:
            left, left_ns = self._detect(self._orb_left, frame.left, n)
            right, right_ns = self._detect(self._orb_right, frame.right, n)
        start = self._timer() if self._timer else 0
        right_x = self._match_stereo(frame, left, right)
        if self._timer:
            self.stage_ns["orb"] = self.stage_ns.get("orb", 0) + left_ns + right_ns
            self.stage_ns["stereo"] = self.stage_ns.get("stereo", 0) + self._timer() - start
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
        li, position = expand_runs(hi - lo)
        ri = order[lo[li] + position]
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
        """SAD patch search along the row on each keypoint's pyramid level, parabola fit.

        The pyramid level is sampled straight from the full image (``cv2.remap``, bilinear, at
        the coordinates ``cv2.resize`` would sample), so no pyramid is built: a (2w+1)² patch
        around the left keypoint and a (2w+1) x (2w+1+2L) strip around the right match.
        """
        w, search = 4, 5  # 9x9 patch, ±5 px on the level
        n = len(li)
        if n == 0:
            return np.zeros(0, np.float32), np.zeros(0, dtype=bool)
        height, width = frame.left.shape
        scale = self._scales[left.octave[li]]
        ul = np.rint(left.xy[li, 0] / scale)
        vl = np.rint(left.xy[li, 1] / scale)
        ur = np.rint(right.xy[ri, 0] / scale)
        level_w = np.rint(width / scale)
        level_h = np.rint(height / scale)
        ok = (
            (vl - w >= 0)
            & (vl + w < level_h)
            & (ul - w >= 0)
            & (ul + w < level_w)
            & (ur - w - search >= 0)
            & (ur + w + search < level_w)
        )
        offsets = np.arange(-w, w + 1, dtype=np.float64)
        strip = np.arange(-w - search, w + search + 1, dtype=np.float64)

        def sample(
            image: NDArray[np.uint8], cols: NDArray[np.float64], rows: NDArray[np.float64]
        ) -> NDArray[np.int16]:
            """Level pixels (cols x rows per match) → full-image bilinear samples."""
            s = scale[:, None, None]
            map_x = ((cols[:, None, :] + 0.5) * s - 0.5).astype(np.float32)
            map_y = ((rows[:, :, None] + 0.5) * s - 0.5).astype(np.float32)
            map_x, map_y = np.broadcast_arrays(map_x, map_y)
            shape = map_x.shape
            out = cv2.remap(
                image,
                np.ascontiguousarray(map_x.reshape(-1, shape[2])),
                np.ascontiguousarray(map_y.reshape(-1, shape[2])),
                cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_REPLICATE,
            )
            return np.asarray(out, dtype=np.int16).reshape(shape)

        rows = vl[:, None] + offsets[None, :]
        patch_l = sample(frame.left, ul[:, None] + offsets[None, :], rows)
        patch_l -= patch_l[:, w : w + 1, w : w + 1]
        strip_r = sample(frame.right, ur[:, None] + strip[None, :], rows)
        # one shift at a time: small int16 temporaries, exact int32 sums (< 81 x 765)
        sad = np.empty((n, 2 * search + 1), dtype=np.int32)
        for shift in range(2 * search + 1):
            diff = strip_r[:, :, shift : shift + 2 * w + 1] - patch_l
            diff -= strip_r[:, w, w + shift, None, None]
            np.abs(diff, out=diff)
            sad[:, shift] = diff.reshape(n, -1).sum(axis=1, dtype=np.int32)
        best = np.argmin(sad, axis=1)
        idx = np.arange(n)
        b = np.clip(best, 1, 2 * search - 1)
        d1, d2, d3 = sad[idx, b - 1], sad[idx, b], sad[idx, b + 1]
        denom = 2.0 * (d1 + d3 - 2.0 * d2)
        with np.errstate(invalid="ignore", divide="ignore"):
            delta = np.where(denom > 0, (d1 - d3) / denom, np.nan)
        ok &= (best > 0) & (best < 2 * search) & (np.abs(delta) < 1.0)
        refined = (scale * (ur + best - search + delta)).astype(np.float32)
        cost = sad[idx, best]
        if np.any(ok):
            ok &= cost <= 2.1 * float(np.median(cost[ok]))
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
