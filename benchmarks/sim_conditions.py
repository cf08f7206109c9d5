"""How much each condition's appearance differs per side: the map-free localization proxy of
:mod:`robotstack.sim.proxy` over stations of the far (south) and window (north) legs of the office
loop. Prints, per side, the mean PnP inlier count and worst camera position error (m) of every
map x query condition pair. A matched pair keeps hundreds of inliers everywhere; a mismatched
pair should collapse on the window side and not on the far side.

    .venv/bin/python benchmarks/sim_conditions.py
"""

from __future__ import annotations

import cv2

from robotstack.runtime.blas import single_threaded_blas
from robotstack.sim.proxy import LocalizationProxy
from robotstack.sim.renderer import StereoRenderer
from robotstack.sim.world import load_world

SIDES = {"far (south leg)": (6.0, 10.0, 14.0), "window (north leg)": (28.0, 32.0, 36.0, 40.0)}


def main() -> None:
    cv2.setNumThreads(1)
    single_threaded_blas()  # as the CLI runs
    world = load_world("office")
    proxy = LocalizationProxy(StereoRenderer(world, seed=1))
    ids = [c.id for c in world.conditions]
    for side, stations in SIDES.items():
        inliers, worst = proxy.table(stations, ids)
        print(f"\n{side}: mean PnP inliers (worst position error, m); rows map, columns query")
        print("       " + "".join(f"   query {q:<10d}" for q in ids))
        for i, m in enumerate(ids):
            cells = "".join(
                f"  {inliers[i, j]:6.0f} ({worst[i, j]:5.2f})  " for j in range(len(ids))
            )
            print(f"map {m} {cells}")


if __name__ == "__main__":
    main()
