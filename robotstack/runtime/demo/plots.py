"""The demo's figures: Fig. 4 (v per map, error per map, valid set over steps; drawn by
:func:`robotstack.selection.plot.plot_fig4`) and Fig. 5 (the localization trajectory coloured by
the selected map, over the reference line and the changed region). matplotlib, Agg backend."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from robotstack.runtime.demo.session import RunResult
from robotstack.runtime.demo.settings import CHANGED_REGION_MIN_Y_M
from robotstack.selection.plot import plot_fig4


def write_fig4(path: Path, result: RunResult, errors: Mapping[str, NDArray[np.float64]]) -> None:
    """Fig. 4 of one condition."""
    plot_fig4(path, [r.trace for r in result.frames], errors)


def write_fig5(path: Path, result: RunResult) -> None:
    """Fig. 5 of one condition: the selected pose at every step, one colour per map (map order:
    C0, C1, ...), grey where no map was selected; the true path and the reference line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5))
    ref = result.reference_xy
    ax.plot(ref[:, 0], ref[:, 1], color="0.75", linewidth=4, label="reference line", zorder=1)
    true_xy = np.asarray(result.path_xy)
    if len(true_xy):
        ax.plot(true_xy[:, 0], true_xy[:, 1], "k-", linewidth=0.6, label="true path", zorder=2)
    ax.axhspan(CHANGED_REGION_MIN_Y_M, 12.0, color="gold", alpha=0.12, label="changed region")
    for index, name in enumerate(result.map_names):
        xy = np.array(
            [
                (r.selected_pose.x, r.selected_pose.y)
                for r in result.frames
                if r.trace.selected == name and r.selected_pose is not None
            ]
        ).reshape(-1, 2)
        ax.scatter(xy[:, 0], xy[:, 1], s=9, color=f"C{index}", label=name, zorder=3)
    none = np.array(
        [(r.truth.x, r.truth.y) for r in result.frames if r.trace.selected is None]
    ).reshape(-1, 2)
    if len(none):
        ax.scatter(none[:, 0], none[:, 1], s=6, color="0.5", marker="x", label="none", zorder=3)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (world = map 1)")
    ax.set_ylabel("y [m]")
    ax.set_title(f"condition {result.condition_id}: trajectory coloured by selected map")
    ax.legend(loc="best", fontsize="small")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
