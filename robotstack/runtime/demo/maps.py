"""Maps 1-4 of the demo: built under conditions 1-4 from a map-construction drive, or reused.

A map-construction drive renders one stereo frame every ``map_spacing_m`` along the route under
the map's condition (its own sensor-noise seed) and runs the ORB front end on each. Two builders
(``DemoSettings.mapper``):

- ``"slam"`` (default, the maps a user can build): the stereo mapper
  (:func:`robotstack.localizers.visual.mapping.build_map`, ORB-SLAM2-style tracking, keyframes,
  local BA) with the drive's wheel odometry (:func:`drive_odometry`) as motion prior and BA
  factor and the floor prior, started at the route's known start pose, so map 1's frame is the
  world frame of the route start; maps 2-4 are then registered to map 1 by
  :func:`~robotstack.localizers.visual.align.align_map` (planar model: one floor; the identity
  as the guess, since every map starts at that pose) and moved into its frame. Errors are
  computed in the world frame = map 1's frame.
- ``"posed"`` (a reference): :func:`map_from_posed_frames` at the simulator's true camera poses (a
  surveyed drive), one keyframe per frame; every map is in the world frame by construction, and
  the alignment to map 1 is the identity (checked: the keyframe lines coincide).

Cache: a map is stored under a key that hashes everything it depends on (world file and the
renderer's ``APPEARANCE_VERSION``, condition, route points, spacing, resolution, mount, seed,
front-end settings, builder (and the ``slam`` builder's :data:`SLAM_CONFIG`) and the map file
format version); a later run with the same key loads it instead of building it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from robotstack.drivers.joyunit import SimNoise
from robotstack.drivers.joyunit.odometry import integrate_arc
from robotstack.drivers.joyunit.profile import load_profile
from robotstack.geometry import Pose2D, wrap_angle
from robotstack.localizers.visual.align import AlignmentConfig, align_map, apply_alignment
from robotstack.localizers.visual.frontend import FrontEnd, FrontEndConfig
from robotstack.localizers.visual.mapfile import FORMAT_VERSION, load_map, save_map
from robotstack.localizers.visual.mapping import MapperConfig
from robotstack.localizers.visual.mapping import build_map as slam_build_map
from robotstack.localizers.visual.model import StereoFeatures, VisualMap
from robotstack.localizers.visual.posed_map import map_from_posed_frames
from robotstack.runtime.demo.settings import DemoSettings
from robotstack.sim import APPEARANCE_VERSION
from robotstack.sim.camera import camera_mount
from robotstack.sim.renderer import StereoRenderer
from robotstack.sim.world import load_world, world_path
from robotstack.tum import Trajectory

#: Progress callback: (frames done, frames in all).
Progress = Callable[[int, int], None]

#: Drive profile of the simulated chair (its wheel geometry for the mapping drive's odometry).
PROFILE = "joyunit-x"

#: Settings of the ``slam`` builder: the floor prior and loop closing on (the chair drives on
#: one floor; the full route is closed); enough new points per keyframe that a turn does not
#: leave tracking with only the close points that rotate out of view (the default 250 closest
#: lost track at the quick route's corner); a keyframe after 0.5 m rather than 0.75 m (the
#: keyframe lines came out 0.04-0.06 m from the route instead of 0.06-0.08 m, quick route).
SLAM_CONFIG = MapperConfig(
    floor=True,
    loop_closing=True,
    min_new_points=1000,
    max_new_points=1000,
    min_keyframe_distance_m=0.5,
)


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
        "appearance": APPEARANCE_VERSION,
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
        "builder": settings.mapper + "-v1",
    }
    if settings.mapper == "slam":
        data["mapper_config"] = dataclasses.asdict(SLAM_CONFIG)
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
    """Drive the route under ``condition_id`` and build its map (see the module docstring);
    a ``slam`` map is not yet aligned (see :func:`align_to_reference`)."""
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
    period_ns = round(settings.map_spacing_m / settings.speed_m_s * 1e9)
    poses: list[NDArray[np.float64]] = []

    def drive() -> Iterator[StereoFeatures]:
        for index, s_m in enumerate(stations):
            pose = route.pose_at(float(s_m))
            frame = renderer.render(pose, condition, stamp_ns=index * period_ns, sequence=index)
            poses.append(renderer.camera_pose(pose))
            yield front_end.extract(frame)
            if progress is not None:
                progress(index + 1, len(stations))

    if settings.mapper == "slam":
        odometry = drive_odometry(
            [route.pose_at(float(s_m)) for s_m in stations],
            period_ns,
            noise=SimNoise.realistic() if settings.odometry_noise else SimNoise(),
            control_period_s=1.0 / settings.control_hz,
            seed=settings.map_seed + condition_id,
        )
        return slam_build_map(
            drive(),
            calibration=renderer.calibration,
            T_base_cam=mount,
            condition=str(condition_id),
            start_pose=route.pose_at(0.0),
            odometry=odometry,
            config=SLAM_CONFIG,
        )
    features = list(drive())
    visual_map = map_from_posed_frames(
        features, poses, T_base_cam=mount, condition=str(condition_id)
    )
    visual_map.aligned_to = "1"
    return visual_map


def drive_odometry(
    truth: list[Pose2D],
    period_ns: int,
    *,
    noise: SimNoise,
    control_period_s: float,
    seed: int,
) -> Trajectory:
    """Wheel odometry (odom → base_link, TUM stamps ``i * period_ns``) of a drive through the
    true poses ``truth`` (world frame, one per frame), as the Joy Unit simulator's drive model
    makes it: between consecutive poses the chair drives the circular arc through both, each
    wheel covering its true ground distance
    (differential drive with the true track = nominal × (1 + ``noise.track_error``)); its
    encoder reports that distance through the wheel's true radius (nominal ×
    (1 + radius error)) with longitudinal slip (``noise.slip_sigma`` per control period, summed
    over the interval), and the odometry integrates it with the nominal geometry. Seeded; the
    odometry starts at the origin. Never the truth itself: a mapper must see the drift."""
    geometry = load_profile(PROFILE).geometry
    track = geometry.track_m
    true_track = track * (1.0 + noise.track_error)
    cycles = max(1.0, period_ns * 1e-9 / control_period_s)
    slip_sigma = noise.slip_sigma / np.sqrt(cycles)
    rng = np.random.default_rng(seed)
    poses = [Pose2D(0.0, 0.0, 0.0)]
    for a, b in itertools.pairwise(truth):
        step = b.relative_to(a)
        dyaw = wrap_angle(b.yaw - a.yaw)
        chord = float(np.hypot(step.x, step.y))
        ds = chord * (0.5 * dyaw) / np.sin(0.5 * dyaw) if abs(dyaw) > 1e-9 else chord  # arc
        measured = []
        for side, radius_error in (
            (-1.0, noise.left_radius_error),
            (1.0, noise.right_radius_error),
        ):
            ground = ds + side * dyaw * true_track / 2.0
            slip = rng.normal(0.0, slip_sigma) if slip_sigma > 0 else 0.0
            measured.append(ground * (1.0 - slip) / (1.0 + radius_error))
        left, right = measured
        poses.append(integrate_arc(poses[-1], 0.5 * (left + right), (right - left) / track))
    return Trajectory.from_poses2d([i * period_ns for i in range(len(poses))], poses)


def align_to_reference(
    visual_map: VisualMap, reference: VisualMap, *, source: str
) -> tuple[VisualMap, dict[str, float | int]]:
    """``visual_map`` registered to ``reference`` (planar model) and moved into its frame, with
    the fit's figures; raises :class:`~robotstack.localizers.visual.align.AlignmentError`
    naming ``source`` when the maps cannot be registered."""
    fit = align_map(
        visual_map,
        reference,
        config=AlignmentConfig(model="planar"),
        source=source,
        guess=np.eye(4),
    )
    aligned = apply_alignment(visual_map, fit.T_align, reference.condition)
    return aligned, {
        "alignment_rms_m": fit.rms_m,
        "alignment_max_m": fit.max_m,
        "alignment_inliers": int(fit.inliers.sum()),
        "alignment_relocalized": fit.n_relocalized,
        "alignment_from_guess": fit.n_seeded,
        "alignment_keyframes": fit.n_keyframes,
    }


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


def align_maps(
    settings: DemoSettings, built: dict[str, Path], cache_dir: Path
) -> dict[str, tuple[Path, dict[str, Any]]]:
    """Every map in the first map's frame: (file to use, alignment figures) by map name.

    ``posed`` maps already share the world frame (the residual of their keyframe lines to the
    first map's is reported). ``slam`` maps are registered by :func:`align_to_reference`; an
    aligned map is cached beside its source (``<stem>.aligned-<reference stem>.map``) with its
    figures in a ``.json`` sidecar.
    """
    names = list(built)
    reference_path = built[names[0]]
    reference = load_map(reference_path)
    out: dict[str, tuple[Path, dict[str, Any]]] = {
        names[0]: (reference_path, {"aligned_to": names[0], "alignment": "reference"})
    }
    for name in names[1:]:
        path = built[name]
        if settings.mapper == "posed":
            residual = alignment_residual_m(reference, load_map(path))
            out[name] = (
                path,
                {"aligned_to": names[0], "alignment": "identity", "residual_m": residual},
            )
            continue
        target = cache_dir / f"{path.stem}.aligned-{reference_path.stem}.map"
        sidecar = target.with_suffix(".json")
        if not (target.is_file() and sidecar.is_file()):
            aligned, figures = align_to_reference(load_map(path), reference, source=str(path))
            save_map(aligned, target)
            sidecar.write_text(json.dumps(figures), encoding="utf-8")
        figures = json.loads(sidecar.read_text(encoding="utf-8"))
        out[name] = (target, {"aligned_to": names[0], "alignment": "align_map", **figures})
    return out


def alignment_residual_m(reference: VisualMap, other: VisualMap) -> float:
    """Largest distance (m) between the keyframe lines of two maps built on the same stations:
    0 when ``other`` already lies in the reference's frame (the demo's maps do)."""
    if reference.n_keyframes != other.n_keyframes:
        return float("inf")
    diff = reference.reference_line[:, :2] - other.reference_line[:, :2]
    return float(np.hypot(diff[:, 0], diff[:, 1]).max())
