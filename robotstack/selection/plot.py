"""A Fig. 4-style figure of a selector run: v per map, localization error per map, and M_pos
membership over the steps. Uses matplotlib's non-interactive Agg backend."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from robotstack.selection.trace import StepTrace


def plot_fig4(
    path: str | Path,
    traces: Sequence[StepTrace],
    errors: Mapping[str, NDArray[np.float64]] | None = None,
) -> None:
    """Write the figure to ``path`` (format from its suffix, e.g. ``.png``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(traces[0].maps) if traces else []
    steps = np.array([t.step for t in traces])
    rows = 3 if errors is not None else 2
    fig, axes = plt.subplots(rows, 1, sharex=True, figsize=(10, 2.4 * rows), squeeze=False)
    ax_v, ax_set = axes[0, 0], axes[-1, 0]
    for index, name in enumerate(names):
        color = f"C{index}"
        v = np.array([np.nan if t.maps[name].v is None else t.maps[name].v for t in traces])
        ax_v.plot(steps, v, color=color, label=name, linewidth=0.8)
        if errors is not None:
            axes[1, 0].plot(steps, errors[name], color=color, linewidth=0.8)
        member = np.array([index if t.maps[name].valid else np.nan for t in traces], dtype=float)
        ax_set.plot(steps, member, color=color, linewidth=3)
    chosen = [names.index(t.selected) if t.selected else np.nan for t in traces]
    ax_set.plot(steps, chosen, "k.", markersize=1.5, label="selected")
    ax_v.set_ylabel("v")
    ax_v.legend(loc="upper right", fontsize="small", ncols=len(names))
    if errors is not None:
        axes[1, 0].set_ylabel("LE [m]")
    ax_set.set_yticks(range(len(names)), names)
    ax_set.set_ylabel("M_pos")
    ax_set.set_xlabel("step")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
