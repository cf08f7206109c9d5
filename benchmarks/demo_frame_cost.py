"""Cost of one demo localization step by stage: render (sim), ORB front end, each map's
localizer, selector; and of one 50 Hz control cycle without a frame (simulator step, driver
poll + odometry, navigator command, driver tick).

Wall time (perf_counter) and this process's CPU time (process_time) are both reported: on a
shared machine the wall figures grow with the load, the CPU figures do not.

    .venv/bin/python benchmarks/demo_frame_cost.py [--cache /tmp/demo-bench-maps]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from robotstack.runtime.demo import session as demo_session
from robotstack.runtime.demo.maps import build_or_load
from robotstack.runtime.demo.settings import quick


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--cache", type=Path, default=Path("/tmp/demo-bench-maps"))
    args = parser.parse_args()
    settings = quick().replace(start_m=2.0, limit_m=8.0, drives=(3,))
    paths = {f"map{c}": build_or_load(settings, c, args.cache)[0] for c in settings.conditions}

    stages: dict[str, list[tuple[float, float]]] = {}

    def timed(name: str, function: Callable[..., Any]) -> Callable[..., Any]:
        def wrapper(*a: Any, **k: Any) -> Any:
            wall, cpu = time.perf_counter(), time.process_time()
            out = function(*a, **k)
            stages.setdefault(name, []).append(
                (time.perf_counter() - wall, time.process_time() - cpu)
            )
            return out

        return wrapper

    # Instrument the classes the session uses, then run one short drive.
    from robotstack.localizers.visual.frontend import FrontEnd
    from robotstack.localizers.visual.localizer import VisualLocalizer
    from robotstack.runtime.navigator import Navigator
    from robotstack.selection.selector import MapSelector
    from robotstack.sim.renderer import StereoRenderer

    StereoRenderer.render = timed("render", StereoRenderer.render)  # type: ignore[method-assign]
    FrontEnd.extract = timed("front end", FrontEnd.extract)  # type: ignore[method-assign]
    VisualLocalizer.update = timed("one map localizer", VisualLocalizer.update)  # type: ignore[method-assign]
    MapSelector.step = timed("selector step", MapSelector.step)  # type: ignore[method-assign]
    Navigator.on_frame = timed("whole frame step", Navigator.on_frame)  # type: ignore[method-assign]
    Navigator.command = timed("navigator command", Navigator.command)  # type: ignore[method-assign]
    wall, cpu = time.perf_counter(), time.process_time()
    result = demo_session.run_condition(settings, 3, paths, reference_map="map1")
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    print(
        f"drive: {len(result.frames)} frames, {result.cycles} control cycles, {result.end_reason}"
    )
    print(
        f"total wall {wall:.1f} s, CPU {cpu:.1f} s "
        f"({cpu / max(1, len(result.frames)):.3f} s CPU per frame)"
    )
    print(f"{'stage':<22}{'calls':>7}{'wall ms (median)':>18}{'CPU ms (median)':>18}")
    for name, samples in stages.items():
        w = statistics.median(s[0] for s in samples) * 1e3
        c = statistics.median(s[1] for s in samples) * 1e3
        print(f"{name:<22}{len(samples):>7}{w:>18.1f}{c:>18.1f}")


if __name__ == "__main__":
    main()
