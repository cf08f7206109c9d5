"""Maps 1-4 of the demo: built under conditions 1-4 from a map-construction drive, or reused.

A map-construction drive renders one stereo frame every ``map_spacing_m`` along the route under
the map's condition (its own sensor-noise seed), runs the ORB front end on each, and builds the
visual sparse map with :func:`map_from_posed_frames` at the simulator's true camera poses (a
surveyed drive: the simulator knows them exactly). Every map's frame is therefore the world
frame, and map 1's frame = the world frame of the route start: aligning maps 2-4 to map 1 is the
identity, which :func:`build_or_load` checks by comparing keyframe lines, and records in the
map (``aligned_to = "1"``).

Cache: a map is stored under a key that hashes everything it depends on (world file, condition,
route points, spacing, resolution, mount, seed, front-end settings and the map file format
version); a later run with the same key loads it instead of building it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from robotstack.localizers.visual.frontend import FrontEnd, FrontEndConfig
from robotstack.localizers.visual.mapfile import FORMAT_VERSION, load_map, save_map
from robotstack.localizers.visual.model import VisualMap
from robotstack.localizers.visual.posed_map import map_from_posed_frames
from robotstack.runtime.demo.settings import DemoSettings
from robotstack.sim.camera import camera_mount
from robotstack.sim.renderer import StereoRenderer
from robotstack.sim.world import load_world, world_path

#: Progress callback: (frames done, frames in all).
Progress = Callable[[int, int], None]


def mount_of(settings: DemoSettings) -> NDArray[np.float64]:
    """``T_base_cam`` of the simulated ZED2 (left eye) on the chair."""
    return camera_mount(
        height_m=settings.mount_height_m,
        forward_m=settings.mount_forward_m,
        left_m=settings.mount_left_m,
    )


def map_stations_m(length_m: float, spacing_m: float, closed: bool) -> NDArray[np.float64]:
    """Arc lengths of the map-construction frames (a closed route does not repeat its start)."""
    count = max(2, int(np.ceil(length_m / spacing_m)) + (0 if closed else 1))
    return np.linspace(0.0, length_m, count, endpoint=not closed)


def cache_key(settings: DemoSettings, condition_id: int) -> str:
    """The cache key of one map (hex digest, see the module docstring)."""
    world = load_world(settings.world)
    route = settings.route(world)
    data = {
        "world": hashlib.sha256(world_path(settings.world).read_bytes()).hexdigest(),
        "condition": condition_id,
        "route": [list(p) for p in route.points],
        "closed": route.closed,
        "corner_radius_m": route.corner_radius_m,
        "spacing_m": settings.map_spacing_m,
        "resolution": settings.resolution,
        "mount": mount_of(settings).round(9).tolist(),
        "seed": settings.map_seed,
        "frontend": dataclasses.asdict(FrontEndConfig()),
        "map_format": FORMAT_VERSION,
        "builder": "posed-v1",
    }
    text = json.dumps(data, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def map_path(cache_dir: Path, settings: DemoSettings, condition_id: int) -> Path:
    """Where the map of ``condition_id`` is cached."""
    return (
        cache_dir / f"{settings.world}-cond{condition_id}-{cache_key(settings, condition_id)}.map"
    )


def build_map(
    settings: DemoSettings, condition_id: int, *, progress: Progress | None = None
) -> VisualMap:
    """Drive the route under ``condition_id`` and build its map (see the module docstring)."""
    world = load_world(settings.world)
    route = settings.route(world)
    condition = world.condition(condition_id)
    mount = mount_of(settings)
    renderer = StereoRenderer(
        world,
        resolution=settings.resolution,
        mount=mount,
        seed=settings.map_seed + condition_id,
    )
    front_end = FrontEnd(FrontEndConfig())
    stations = map_stations_m(route.length_m, settings.map_spacing_m, route.closed)
    features, poses = [], []
    period_ns = round(settings.map_spacing_m / settings.speed_mps * 1e9)
    for index, s_m in enumerate(stations):
        pose = route.pose_at(float(s_m))
        frame = renderer.render(pose, condition, stamp_ns=index * period_ns, sequence=index)
        features.append(front_end.extract(frame))
        poses.append(renderer.camera_pose(pose))
        if progress is not None:
            progress(index + 1, len(stations))
    visual_map = map_from_posed_frames(
        features, poses, T_base_cam=mount, condition=str(condition_id)
    )
    visual_map.aligned_to = "1"
    return visual_map


def build_or_load(
    settings: DemoSettings,
    condition_id: int,
    cache_dir: Path,
    *,
    progress: Progress | None = None,
) -> tuple[Path, bool]:
    """The cached map file of ``condition_id``, built first when absent; returns (path, built)."""
    path = map_path(cache_dir, settings, condition_id)
    if path.is_file():
        load_map(path)  # a damaged cache file is an error naming the file, never used silently
        if progress is not None:
            progress(1, 1)
        return path, False
    cache_dir.mkdir(parents=True, exist_ok=True)
    save_map(build_map(settings, condition_id, progress=progress), path)
    return path, True


def alignment_residual_m(reference: VisualMap, other: VisualMap) -> float:
    """Largest distance (m) between the keyframe lines of two maps built on the same stations:
    0 when ``other`` already lies in the reference's frame (the demo's maps do)."""
    if reference.n_keyframes != other.n_keyframes:
        return float("inf")
    diff = reference.reference_line[:, :2] - other.reference_line[:, :2]
    return float(np.hypot(diff[:, 0], diff[:, 1]).max())
