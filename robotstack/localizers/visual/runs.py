"""Vectorised handling of variable-length runs (the rows of a CSR structure, grid cells)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def expand_runs(counts: NDArray[np.int64]) -> tuple[NDArray[np.intp], NDArray[np.int64]]:
    """For runs of ``counts`` (R,) elements laid end to end: each element's run and its
    position inside the run, e.g. counts ``[2, 0, 3]`` → runs ``[0, 0, 2, 2, 2]``, positions
    ``[0, 1, 0, 1, 2]``."""
    owner = np.repeat(np.arange(len(counts)), counts)
    first = np.cumsum(counts) - counts
    return owner, np.arange(len(owner), dtype=np.int64) - first[owner]
