"""A frame's keypoints binned per pyramid level in square cells, for radius searches.

Built once per frame (:attr:`StereoFeatures.grid <robotstack.localizers.visual.model.
StereoFeatures.grid>`) and shared by every query and every map. Pixels: x right, y down.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from robotstack.localizers.visual.runs import expand_runs
from robotstack.stereo import StereoCalibration


class KeypointGrid:
    """Keypoints in cells of ``cell_px`` at octave 0, growing with each octave's scale.

    Search radii grow with the octave too, so a query looks at one to four cells per level and
    only at the levels it asks for. All levels share one flat cell index, so a query over any
    number of levels costs a fixed number of array operations, not one round per level.
    """

    def __init__(
        self,
        keypoints_px: NDArray[np.float32],
        octaves: NDArray[np.int8],
        calibration: StereoCalibration,
        *,
        cell_px: float = 16.0,
        scale_factor: float = 1.2,
    ) -> None:
        self.keypoints_px = keypoints_px.astype(np.float64)
        self.octaves = octaves.astype(np.int64)
        self._n_levels = int(self.octaves.max()) + 1 if len(self.octaves) else 0
        self._cell = float(cell_px) * scale_factor ** np.arange(self._n_levels, dtype=np.float64)
        self._n_cols = np.ceil(calibration.width / self._cell).astype(np.int64) + 1
        self._n_rows = np.ceil(calibration.height / self._cell).astype(np.int64) + 1
        self._offset = np.r_[0, np.cumsum(self._n_cols * self._n_rows)].astype(np.int64)
        if not len(self.octaves):
            self._order = np.zeros(0, np.intp)
            self._starts = np.zeros(1, np.int64)
            return
        cell_id = self._cell_ids(self.octaves, self.keypoints_px[:, 0], self.keypoints_px[:, 1])
        self._order = np.argsort(cell_id, kind="stable")
        self._starts = np.searchsorted(cell_id[self._order], np.arange(self._offset[-1] + 1))

    def _cell_ids(
        self, level: NDArray[np.int64], x: NDArray[np.float64], y: NDArray[np.float64]
    ) -> NDArray[np.int64]:
        cell = self._cell[level]
        cx = np.clip(np.floor(x / cell).astype(np.int64), 0, self._n_cols[level] - 1)
        cy = np.clip(np.floor(y / cell).astype(np.int64), 0, self._n_rows[level] - 1)
        ids: NDArray[np.int64] = self._offset[level] + cy * self._n_cols[level] + cx
        return ids

    def candidates(
        self,
        query_px: NDArray[np.float64],
        radius_px: NDArray[np.float64],
        min_octave: NDArray[np.int64],
        max_octave: NDArray[np.int64],
    ) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """All (query, keypoint) pairs with the keypoint within ``radius_px`` of the query and
        its octave in ``[min_octave, max_octave]`` (all arrays per query)."""
        empty = np.zeros(0, np.intp), np.zeros(0, np.intp)
        if self._n_levels == 0 or len(query_px) == 0:
            return empty
        lo = np.maximum(min_octave, 0)
        hi = np.minimum(max_octave, self._n_levels - 1)
        n_levels = np.where(np.all(np.isfinite(query_px), axis=1), np.maximum(hi - lo + 1, 0), 0)
        # one entry per (query, level), then one per cell of the square around the query
        query, step = expand_runs(n_levels)
        level = lo[query] + step
        cell = self._cell[level]
        x, y, r = query_px[query, 0], query_px[query, 1], radius_px[query]
        n_cols, n_rows = self._n_cols[level], self._n_rows[level]
        x0 = np.clip(np.floor((x - r) / cell).astype(np.int64), 0, n_cols - 1)
        x1 = np.clip(np.floor((x + r) / cell).astype(np.int64), 0, n_cols - 1)
        y0 = np.clip(np.floor((y - r) / cell).astype(np.int64), 0, n_rows - 1)
        y1 = np.clip(np.floor((y + r) / cell).astype(np.int64), 0, n_rows - 1)
        width = x1 - x0 + 1
        entry, within = expand_runs(width * (y1 - y0 + 1))
        cell_id = (
            self._offset[level[entry]]
            + (y0[entry] + within // width[entry]) * n_cols[entry]
            + x0[entry]
            + within % width[entry]
        )
        start, stop = self._starts[cell_id], self._starts[cell_id + 1]
        slot, offset = expand_runs(stop - start)
        pair_query = query[entry[slot]]
        keypoint = self._order[start[slot] + offset]
        d2 = np.sum((self.keypoints_px[keypoint] - query_px[pair_query]) ** 2, axis=1)
        keep = d2 <= radius_px[pair_query] ** 2
        return pair_query[keep].astype(np.intp), keypoint[keep].astype(np.intp)
