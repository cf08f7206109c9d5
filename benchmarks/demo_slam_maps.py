"""Benchmark: the demo's ``slam`` maps 1-4 against the simulator's truth.

Builds maps 1-4 exactly as ``robotstack demo --mapper slam`` does
(:func:`robotstack.runtime.demo.maps.build_map`: map-construction drive, wheel odometry with
drive noise, mapper with floor prior and loop closing), registers maps 2-4 to map 1
(:func:`~robotstack.runtime.demo.maps.align_to_reference`), and reports per map: keyframes,
their spacing along the line and the median number of points a keyframe observes (the
localizer asks a relocalization for ``reloc_support_fraction`` of it), the mapping rate
(render + front end + mapper, CPU time of this process), the keyframe line's planar distance
to the true route at the keyframes' stations (max, RMS), the scale of the line against the route
(least-squares similarity fit of the line to the true positions: above 1, the map is too small;
the RMS left after that fit shows how much of the error is scale), and for maps 2-4 the alignment
(relocalized / from the guess / inliers, residual RMS and max) and the aligned line's error.
Nothing is cached.

    .venv/bin/python benchmarks/demo_slam_maps.py            # quick route
    .venv/bin/python benchmarks/demo_slam_maps.py --full     # the 49 m loop
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np
from numpy.typing import NDArray

from robotstack.evaluation import fit_similarity
from robotstack.localizers.visual.align import AlignmentError
from robotstack.localizers.visual.model import VisualMap
from robotstack.localizers.visual.place import point_keyframe_matrix
from robotstack.runtime.blas import single_threaded_blas
from robotstack.runtime.demo.maps import align_to_reference, build_map, map_stations_m
from robotstack.runtime.demo.settings import DemoSettings, full, quick
from robotstack.sim.world import load_world


def true_line(visual_map: VisualMap, settings: DemoSettings) -> NDArray[np.float64]:
    """(K, 2) true planar positions of the keyframes' base_link (the route at their stations)."""
    route = settings.route(load_world(settings.world))
    stations = map_stations_m(route.length_m, settings.map_spacing_m, route.closed)
    period_ns = round(settings.map_spacing_m / settings.speed_m_s * 1e9)
    truth = [
        route.pose_at(float(stations[round(int(s) / period_ns)])) for s in visual_map.kf_stamps_ns
    ]
    return np.array([(p.x, p.y) for p in truth])


def line_error_m(visual_map: VisualMap, settings: DemoSettings) -> NDArray[np.float64]:
    """Planar distance of each keyframe's base_link to the true pose at its station."""
    xy = true_line(visual_map, settings)
    return np.asarray(np.hypot(*(visual_map.reference_line[:, :2] - xy).T))


def line_scale(visual_map: VisualMap, settings: DemoSettings) -> tuple[float, float]:
    """Scale of the similarity fit of the keyframe line to the true positions and the RMS (m)
    of the residuals after it."""
    line, xy = visual_map.reference_line[:, :2], true_line(visual_map, settings)
    scale, rotation, offset = fit_similarity(line, xy, with_scale=True)
    residual = xy - (scale * line @ rotation.T + offset)
    return scale, float(np.sqrt(np.mean(np.sum(residual**2, axis=1))))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--full", action="store_true", help="the 49 m loop instead of quick")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    single_threaded_blas()  # as the CLI runs
    settings = (full() if args.full else quick()).replace(mapper="slam")
    maps: dict[int, VisualMap] = {}
    for c in settings.conditions:
        frames = [0]

        def progress(done: int, _total: int, frames: list[int] = frames) -> None:
            frames[0] = done

        t0 = time.process_time()
        maps[c] = build_map(settings, c, progress=progress)
        cpu = time.process_time() - t0
        err = line_error_m(maps[c], settings)
        per_keyframe = np.diff(point_keyframe_matrix(maps[c]).tocsc().indptr)
        spacing = np.hypot(*np.diff(maps[c].reference_line[:, :2], axis=0).T)
        scale, scaled_rms = line_scale(maps[c], settings)
        print(
            f"map {c}: {maps[c].n_keyframes} keyframes (spacing median {np.median(spacing):.2f} m, "
            f"max {spacing.max():.2f} m; median {np.median(per_keyframe):.0f} points observed per "
            f"keyframe, {maps[c].n_points} points), {frames[0]} frames, "
            f"{frames[0] / cpu:.1f} frames/s CPU (render + front end + mapper); line error "
            f"max {err.max():.3f} m, RMS {np.sqrt(np.mean(err**2)):.3f} m; scale to the route "
            f"{scale:.4f} (RMS {scaled_rms:.3f} m after it)",
            flush=True,
        )
    reference = maps[settings.conditions[0]]
    for c in settings.conditions[1:]:
        try:
            aligned, fig = align_to_reference(maps[c], reference, source=f"map {c}")
        except AlignmentError as error:
            print(f"align {c}: refused: {error}")
            continue
        err = line_error_m(aligned, settings)
        print(
            f"align {c}: {fig['alignment_relocalized']}/{fig['alignment_keyframes']} relocalized "
            f"({fig['alignment_from_guess']} tracked from the guess), "
            f"{fig['alignment_inliers']} inliers, residual RMS {fig['alignment_rms_m']:.3f} m, "
            f"max {fig['alignment_max_m']:.3f} m; aligned line error max {err.max():.3f} m"
        )


if __name__ == "__main__":
    main()
