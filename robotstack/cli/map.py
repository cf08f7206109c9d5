"""``robotstack map``: build visual sparse maps, align them to a reference, summarise them.

- ``map build --source SOURCE --out FILE``: run the front end and the mapper over a stereo
  source (``kitti:DIR``, ``sim:office?condition=1&route=loop``, ``video:...``, ``zed2:...``) and
  save the map (:mod:`robotstack.localizers.visual.mapfile` format); optionally the keyframe
  and every-frame trajectories as TUM files. The build runs through
  :mod:`robotstack.localizers.visual.atlas`: a frame no odometry bridge can place starts a new
  submap, merged where a place is recognised (``--no-submaps``: the build stops instead, exit
  status 2, nothing written). Every bridge, lost frame, submap and merge is logged and stored in
  the map; the tracking methods are summed up at the end. Submaps that never linked are written
  beside the map and the command exits 1, as it does when the main map is not the one
  ``--start-pose`` anchors.
- ``map align --reference A.map B.map ...``: register each map to the reference
  (:mod:`robotstack.localizers.visual.align`), print the residuals, write the aligned maps.
- ``map info FILE``: keyframes, points, reference line length, file size, condition, alignment,
  the build's events; ``--keyframes-tum OUT`` writes the keyframe trajectory.

Outputs are checked before the work starts and never overwritten without ``--force``
(:mod:`robotstack.cli.outputs`).
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path

import click
import numpy as np
from numpy.typing import NDArray
from rich.console import Console
from rich.table import Table

from robotstack.cli.localize import parse_frames
from robotstack.cli.outputs import atomic_outputs, check_outputs
from robotstack.clock import MonotonicClock, ns_to_seconds
from robotstack.errors import InputError, RobotstackError
from robotstack.geometry import Pose2D
from robotstack.localizers.visual.align import AlignmentConfig, align_map, apply_alignment
from robotstack.localizers.visual.atlas import AtlasConfig, AtlasMap, build_atlas
from robotstack.localizers.visual.frontend import FrontEnd, FrontEndConfig
from robotstack.localizers.visual.geometry3d import invert_pose, rotation_angle
from robotstack.localizers.visual.mapfile import load_map, map_summary, save_map
from robotstack.localizers.visual.mapping import MapperConfig, TrackResult
from robotstack.localizers.visual.model import (
    EVENT_KINDS,
    BuildEvent,
    StereoFeatures,
    VisualMap,
)
from robotstack.runtime.robot_config import CameraMount
from robotstack.runtime.stream_localization import wanted
from robotstack.sources import open_source, parse_source_spec
from robotstack.tum import Trajectory, read_tum, trajectory_from_matrices, write_tum


def _floats(text: str, count: int, option: str) -> list[float]:
    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise click.BadParameter(f"not numbers: {text!r}", param_hint=option) from None
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise click.BadParameter(
            f"expected {count} finite numbers, got {text!r}", param_hint=option
        )
    return values


def camera_mount(source: object, mount: str | None) -> NDArray[np.float64]:
    """``T_base_cam``: from ``--mount`` when given, else the source's own mount when it knows
    one (the simulator does), else the camera at base_link (KITTI and other datasets)."""
    if mount:
        return CameraMount(*_floats(mount, 6, "--mount")).T_base_cam()
    own = getattr(source, "T_base_cam", None)
    if isinstance(own, np.ndarray) and own.shape == (4, 4):
        return np.asarray(own, dtype=np.float64)
    return CameraMount().T_base_cam()


TRAJECTORY_FRAMES = ("base_link", "camera")


def pose_trajectory(
    stamps_ns: NDArray[np.int64],
    T_map_cam: NDArray[np.float64],
    T_base_cam: NDArray[np.float64],
    frame: str,
) -> Trajectory:
    """Poses in the map frame, stamped (ns): of base_link (``T_map_cam · T_base_cam⁻¹``,
    robotstack's localizer convention) or of the left camera's optical frame (``T_map_cam``, as
    ORB-SLAM writes its trajectories)."""
    if frame not in TRAJECTORY_FRAMES:
        raise InputError(f"unknown frame {frame!r} ({', '.join(TRAJECTORY_FRAMES)})")
    poses = np.asarray(T_map_cam, dtype=np.float64).reshape(-1, 4, 4)
    if frame == "base_link":
        poses = poses @ invert_pose(T_base_cam)
    return trajectory_from_matrices(np.asarray(stamps_ns, dtype=np.int64), poses)


def default_floor(source_spec: str) -> bool:
    """The floor prior's default: on for the chair's own sources (it drives on one floor), off
    for ``kitti:`` folders (a car on sloped roads)."""
    return parse_source_spec(source_spec).scheme != "kitti"


#: Tracking methods of :class:`TrackResult` logged by the atlas or not at all: vision's, and
#: the odometry bridge (a ``bridge`` event); any other is logged frame by frame here.
LOGGED_METHODS = frozenset({"init", "motion", "keyframe", "odometry"})
METHOD_NAMES = {"odometry": "odometry (bridges)", "keyframe": "last-keyframe fallback"}


@dataclass
class BuildLog:
    """Counts of a build's frames by tracking method (:class:`TrackResult.method`; frames
    skipped before the map could start count as ``"waiting"``), the tracked frames' poses and
    the keyframes culled; ``submaps``: the submap each tracked frame's pose is in (all 0 for a
    build without submaps)."""

    methods: Counter[str] = field(default_factory=Counter)
    stamps_ns: list[int] = field(default_factory=list)
    T_map_cam: list[NDArray[np.float64]] = field(default_factory=list)
    submaps: list[int] = field(default_factory=list)
    keyframes_inserted: int = 0
    keyframes_culled: int = 0

    def add(self, result: TrackResult, submap: int = 0) -> None:
        """Count one frame (``"waiting"``: a frame before the map could start) of ``submap``."""
        waiting = result.method == "init" and not result.keyframe
        method = "waiting" if waiting else result.method
        self.methods[method] += 1
        self.keyframes_inserted += int(result.keyframe)
        self.keyframes_culled += result.culled_keyframes
        if not waiting:
            self.stamps_ns.append(result.stamp_ns)
            self.T_map_cam.append(result.T_map_cam)
            self.submaps.append(submap)

    def frames_in(self, atlas_map: AtlasMap) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """Stamps (ns) and ``T_map_cam`` (in the merged map's frame) of the tracked frames of
        the submaps merged into ``atlas_map`` (frames of other submaps left out)."""
        rows = [i for i, s in enumerate(self.submaps) if s in atlas_map.T_map_submap]
        poses = [atlas_map.T_map_submap[self.submaps[i]] @ self.T_map_cam[i] for i in rows]
        return (
            np.array([self.stamps_ns[i] for i in rows], dtype=np.int64),
            np.array(poses, dtype=np.float64).reshape(-1, 4, 4),
        )

    @property
    def frames(self) -> int:
        """Frames the mapper was given."""
        return sum(self.methods.values())

    def summary(self) -> str:
        """``tracking: motion 480, ..., odometry (bridges) 2; ...``: the known methods in a fixed
        order, then any other the mapper reported."""
        order = ["init", "motion", "keyframe", "odometry", "waiting"]
        order += sorted(set(self.methods) - set(order))
        parts = [f"{METHOD_NAMES.get(m, m)} {self.methods[m]}" for m in order if self.methods[m]]
        return (
            f"tracking: {', '.join(parts)}; {self.keyframes_inserted} keyframes inserted, "
            f"{self.keyframes_culled} culled"
        )


def placement_line(result: TrackResult) -> str | None:
    """The log line of a frame placed by a method the mapper may add later (``None`` for
    vision's methods and the odometry bridge, which the atlas logs as a ``bridge`` event)."""
    if result.method in LOGGED_METHODS:
        return None
    where = f"frame {result.sequence} ({ns_to_seconds(result.stamp_ns):.3f} s)"
    return f"{where}: not tracked by vision: placed by {result.method!r}"


def event_counts(events: tuple[BuildEvent, ...]) -> str:
    """``lost 2, submap 2, merge 1, bridge 3``: a build's events by kind (``EVENT_KINDS``
    order), ``none`` for a build that never lost track nor bridged a frame."""
    counts = Counter(e.kind for e in events)
    return ", ".join(f"{k} {counts[k]}" for k in EVENT_KINDS if counts[k]) or "none"


def submap_path(out_path: Path, submap: int) -> Path:
    """Where a separate submap of a build to ``out_path`` goes: ``STEM.submapN.map`` beside it
    (``N``: the id of its first submap)."""
    return out_path.with_name(f"{out_path.stem}.submap{submap}{out_path.suffix or '.map'}")


def existing_submap_files(out_path: Path) -> list[Path]:
    """Separate submap files of an earlier build to ``out_path`` (see :func:`submap_path`)."""
    if not out_path.parent.is_dir():
        return []
    return sorted(out_path.parent.glob(f"{out_path.stem}.submap*{out_path.suffix or '.map'}"))


def keyframe_trajectory(visual_map: VisualMap, frame: str) -> Trajectory:
    """The map's keyframes (driving order, after bundle adjustment and loop closing) as a
    trajectory in ``frame`` (see :func:`pose_trajectory`)."""
    return pose_trajectory(
        visual_map.kf_stamps_ns, visual_map.kf_T_map_cam, visual_map.T_base_cam, frame
    )


TRAJECTORY_FRAME_OPTION = click.option(
    "--trajectory-frame",
    type=click.Choice(TRAJECTORY_FRAMES),
    default="base_link",
    show_default=True,
    help="Whose pose the TUM files hold, in the map frame: base_link (robotstack's convention, "
    "as the localizers write) or the left camera's optical frame (as ORB-SLAM writes).",
)
FORCE_OPTION = click.option("--force", is_flag=True, help="Overwrite existing output files.")


@click.group(name="map")
def map_group() -> None:
    """Build, align and inspect visual sparse maps.

    \b
    Example:
      robotstack map info c2.map
    """


@map_group.command()
@click.option("--source", "source_spec", required=True, help="Stereo source spec.")
@click.option(
    "--out", "out_path", required=True, type=click.Path(path_type=Path), help="Map file to write."
)
@click.option("--condition", default="", help="Condition label stored in the map.")
@click.option(
    "--odometry",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Wheel odometry (TUM, odom→base_link, stamped like the source): motion prior, "
    "odometry factor in local BA, and the bridge over frames vision cannot place.",
)
@click.option(
    "--floor/--no-floor",
    default=None,
    help="Floor prior: base_link stays at the first keyframe's height and level. Default: on, "
    "except for kitti: sources (a car on sloped roads); the chair drives on one floor.",
)
@click.option(
    "--loop-closing/--no-loop-closing",
    default=False,
    show_default=True,
    help="Close loops when the map is finished (planar pose graph: needs the floor prior).",
)
@click.option("--start-pose", help="x,y,yaw (m, m, rad) of the first keyframe's base_link.")
@click.option(
    "--mount",
    help="Camera mount x,y,z,roll,pitch,yaw (m, rad) in base_link (default: the source's own "
    "mount, else all zero).",
)
@click.option("--frames", "frames_text", help="START:STOP:STEP of the source's frames.")
@click.option("--features", type=int, default=None, help="ORB features per frame.")
@click.option(
    "--trajectory",
    "kf_tum",
    type=click.Path(path_type=Path),
    help="Write the keyframe trajectory (TUM, after bundle adjustment and loop closing).",
)
@click.option(
    "--frames-trajectory",
    "frames_tum",
    type=click.Path(path_type=Path),
    help="Write every placed frame's pose as tracked (TUM; frames before the map started are "
    "left out).",
)
@click.option(
    "--submaps/--no-submaps",
    default=True,
    show_default=True,
    help="When tracking is lost (and no odometry bridges it), close the map as a submap, "
    "relocalize, start a new submap and merge it where a place is recognised. Submaps that "
    "never link are written as OUT-stem.submapN.map and the command exits 1. --no-submaps: "
    "a lost frame stops the build (exit status 2, nothing written).",
)
@TRAJECTORY_FRAME_OPTION
@FORCE_OPTION
@click.pass_context
def build(
    ctx: click.Context,
    *,
    source_spec: str,
    out_path: Path,
    condition: str,
    odometry: Path | None,
    floor: bool | None,
    loop_closing: bool,
    start_pose: str | None,
    mount: str | None,
    frames_text: str | None,
    features: int | None,
    kf_tum: Path | None,
    frames_tum: Path | None,
    trajectory_frame: str,
    submaps: bool,
    force: bool,
) -> None:
    """Build a map from a stereo source and save it.

    Logs every frame vision did not track (a wheel odometry bridge) and ends with the count of
    frames per tracking method. Without odometry a frame vision cannot place closes the map as
    a submap and starts a new one, merged where a place is recognised: every bridge, lost
    frame, relocalization, submap and merge is logged and stored in the map. Exit status 1
    (every map written) when submaps never linked to the main map (written beside it) or, with
    --start-pose, when the main map lacks submap 0, the one that pose anchors. With
    --no-submaps a lost frame stops the build (exit status 2, nothing written).

    \b
    Examples:
      robotstack map build --source "sim:office?condition=2&route=loop" \\
        --out c2.map --condition 2
      robotstack map build --source kitti:DIR --out kitti.map --frames ::2
    """
    outputs = {"--out": out_path, "--trajectory": kf_tum, "--frames-trajectory": frames_tum}
    check_outputs(outputs, force=force)
    if submaps and not force and (earlier := existing_submap_files(out_path)):
        raise click.BadParameter(
            f"{earlier[0]} exists (a submap of an earlier build; pass --force to overwrite)",
            param_hint="--out",
        )
    on_floor = default_floor(source_spec) if floor is None else floor
    if loop_closing and not on_floor:
        raise click.UsageError(
            "--loop-closing needs the floor prior (its pose graph is planar), which is off "
            "(--no-floor, or the default for kitti: sources): pass --floor or drop --loop-closing"
        )
    config = MapperConfig(floor=on_floor, loop_closing=loop_closing)
    start = Pose2D(*_floats(start_pose, 3, "--start-pose")) if start_pose else None
    frames = parse_frames(frames_text)
    front_end = FrontEnd(FrontEndConfig(n_features=features) if features else None)
    trajectory = read_tum(odometry) if odometry else None
    console = Console(stderr=True, soft_wrap=True)
    source = open_source(source_spec, clock=MonotonicClock())
    T_base_cam = camera_mount(source, mount)
    log = BuildLog()
    console.print(
        f"floor prior {'on' if on_floor else 'off'}"
        f"{' (default for this source)' if floor is None else ''}, loop closing "
        f"{'on' if loop_closing else 'off'}, wheel odometry {odometry or 'none'}"
    )

    def stream() -> Iterator[StereoFeatures]:
        index = -1
        while (frame := source.read()) is not None:
            index += 1
            if wanted(index, frames):
                yield front_end.extract(frame)

    def progress(result: TrackResult, submap: int = 0) -> None:
        log.add(result, submap)
        if (line := placement_line(result)) is not None:
            console.print(line)
        if log.frames % 25 == 0:
            console.print(
                f"frame {result.sequence}: {log.keyframes_inserted} keyframes inserted, "
                f"{result.n_inliers} inliers"
            )

    def event(item: BuildEvent) -> None:
        console.print(item.line(), markup=False, highlight=False)

    try:
        maps = build_atlas(
            stream(),
            calibration=source.calibration,
            T_base_cam=T_base_cam,
            condition=condition,
            start_pose=start,
            odometry=trajectory,
            config=config,
            atlas_config=AtlasConfig(new_submaps=submaps),
            on_frame=progress,
            on_event=event,
        )
    finally:
        source.close()
        console.print(log.summary())
    separate = {submap_path(out_path, m.submaps[0]): m for m in maps[1:]}
    submap_outputs = {f"submap {m.submaps[0]}": p for p, m in separate.items()}
    main = maps[0]
    console.print(f"events: {event_counts(main.visual_map.build_events)}", markup=False)
    # checked again: nothing may have appeared there meanwhile
    with atomic_outputs(outputs | submap_outputs, force=force) as staged:
        save_map(main.visual_map, staged["--out"])
        if kf_tum is not None:
            keyframes = keyframe_trajectory(main.visual_map, trajectory_frame)
            write_tum(staged["--trajectory"], keyframes)
        if frames_tum is not None:
            stamps_ns, T_map_cam = log.frames_in(main)
            poses = pose_trajectory(stamps_ns, T_map_cam, T_base_cam, trajectory_frame)
            write_tum(staged["--frames-trajectory"], poses)
        for option, other in zip(submap_outputs, separate.values(), strict=True):
            save_map(other.visual_map, staged[option])
    click.echo(f"{out_path}: {log.frames} frames, {_map_line(main, out_path)}")
    for path, other in separate.items():
        click.echo(f"{path}: separate map, {_map_line(other, path)}")
    for stale in sorted(set(existing_submap_files(out_path)) - set(separate)):
        console.print(f"{stale}: a submap of an earlier build (left as it was)", markup=False)
    failed = False
    if separate:
        console.print(
            f"{len(separate)} submap(s) share no recognised place with the main map and were "
            "written beside it, in their own frames (see the [separate] lines; `map align` can "
            "register them once they overlap a map)",
            markup=False,
        )
        failed = True
    if start is not None and 0 not in main.submaps:
        console.print(
            f"{out_path} is not in the --start-pose frame: that frame is submap 0's, which is "
            f"not in the main map (submaps {', '.join(str(s) for s in main.submaps)}; its frame "
            "is its first keyframe's base_link, see the [dropped]/[separate] lines)",
            markup=False,
        )
        failed = True
    if failed:
        ctx.exit(1)


def _map_line(atlas_map: AtlasMap, path: Path) -> str:
    summary = map_summary(atlas_map.visual_map)
    ids = ", ".join(str(s) for s in atlas_map.submaps)
    return (
        f"{summary['keyframes']} keyframes, {summary['map_points']} points, route "
        f"{float(summary['route_length_m']):.1f} m, "  # type: ignore[arg-type]
        f"{path.stat().st_size / 1e6:.2f} MB"
        + (f", submaps {ids}" if len(atlas_map.submaps) > 1 or atlas_map.submaps[0] else "")
    )


@map_group.command()
@click.option(
    "--reference",
    "reference_path",
    required=True,
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
)
@click.argument(
    "maps", nargs=-1, required=True, type=click.Path(exists=True, dir_okay=False, path_type=Path)
)
@click.option(
    "--out-dir",
    type=click.Path(file_okay=False, path_type=Path),
    help="Where the aligned maps go (same names); default: NAME.aligned.map beside each input.",
)
@click.option("--model", type=click.Choice(["se3", "planar"]), default="se3", show_default=True)
@click.option(
    "--same-start",
    is_flag=True,
    help="The maps were built from the reference's start pose (e.g. `map build --odometry` "
    "from one docking spot): keyframes place recognition misses are tracked from their own "
    "pose in the reference (an identity guess); the fit and its checks are unchanged.",
)
@click.option("--json", "as_json", is_flag=True, help="Print machine-readable JSON.")
@FORCE_OPTION
def align(
    *,
    reference_path: Path,
    maps: tuple[Path, ...],
    out_dir: Path | None,
    model: str,
    same_start: bool,
    as_json: bool,
    force: bool,
) -> None:
    """Align maps to a reference map (relocalized keyframes + robust rigid fit).

    \b
    Example:
      robotstack map align --reference c1.map c2.map c3.map --out-dir aligned/
      robotstack map align --model planar --same-start --reference day.map night.map
    """
    targets = {
        path: (out_dir / path.name) if out_dir else path.with_suffix(".aligned.map")
        for path in maps
    }
    # an output is named after its input map (the argument that gave it)
    check_outputs({str(path): target for path, target in targets.items()}, force=force)
    reference = load_map(reference_path)
    label = reference.condition or reference_path.stem
    config = AlignmentConfig(model=model)
    rows: list[dict[str, object]] = []
    failures: list[str] = []
    for path in maps:
        if path.resolve() == reference_path.resolve():
            raise InputError("is the reference itself", source=str(path))
        visual_map = load_map(path)
        try:
            result = align_map(
                visual_map,
                reference,
                config=config,
                source=str(path),
                guess=np.eye(4) if same_start else None,
            )
        except RobotstackError as exc:
            failures.append(str(exc))
            rows.append({"map": str(path), "error": str(exc)})
            continue
        target = targets[path]
        with atomic_outputs({str(path): target}, force=force) as staged:
            save_map(apply_alignment(visual_map, result.T_align, label), staged[str(path)])
        rows.append(
            {
                "map": str(path),
                "out": str(target),
                "keyframes": result.n_keyframes,
                "relocalized": result.n_relocalized,
                "from_start": result.n_seeded,
                "inliers": result.n_inliers,
                "inlier_ratio": result.inlier_ratio,
                "rms_m": result.rms_m,
                "max_m": result.max_m,
                "rotation_rms_deg": math.degrees(result.rotation_rms_rad),
                "translation_m": result.translation_m,
                "rotation_deg": math.degrees(result.rotation_rad),
                "T_align": result.T_align.tolist(),
            }
        )
    if as_json:
        click.echo(json.dumps({"reference": str(reference_path), "maps": rows}, indent=2))
    else:
        table = Table(title=f"alignment to {reference_path} ({model})")
        columns = ("map", "reloc.", "inliers", "RMS m", "max m", "rot. RMS °", "|t| m", "angle °")
        for column in columns:
            table.add_column(column)
        for row in rows:
            if "error" in row:
                table.add_row(str(row["map"]), "[red]refused[/red]", "", "", "", "", "", "")
                continue
            table.add_row(
                str(row["map"]),
                f"{row['relocalized']}/{row['keyframes']}"
                + (f" ({row['from_start']} from start)" if row["from_start"] else ""),
                f"{row['inliers']} ({float(row['inlier_ratio']):.0%})",  # type: ignore[arg-type]
                f"{row['rms_m']:.3f}",
                f"{row['max_m']:.3f}",
                f"{row['rotation_rms_deg']:.2f}",
                f"{row['translation_m']:.3f}",
                f"{row['rotation_deg']:.2f}",
            )
        Console().print(table)
    if failures:
        raise RobotstackError("; ".join(failures))


@map_group.command()
@click.argument("path", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print machine-readable JSON.")
@click.option(
    "--keyframes-tum",
    "kf_tum",
    type=click.Path(path_type=Path),
    help="Write the map's keyframe trajectory (TUM, driving order).",
)
@TRAJECTORY_FRAME_OPTION
@FORCE_OPTION
def info(
    path: Path, as_json: bool, kf_tum: Path | None, trajectory_frame: str, force: bool
) -> None:
    """Summarise a map file (and write its keyframe trajectory).

    \b
    Example:
      robotstack map info c2.map --keyframes-tum kf.tum
    """
    check_outputs({"--keyframes-tum": kf_tum}, force=force)
    if kf_tum is not None and kf_tum.resolve() == path.resolve():
        raise click.BadParameter("is the map itself", param_hint="--keyframes-tum")
    visual_map = load_map(path)
    if kf_tum is not None:
        with atomic_outputs({"--keyframes-tum": kf_tum}, force=force) as staged:
            write_tum(staged["--keyframes-tum"], keyframe_trajectory(visual_map, trajectory_frame))
    summary = map_summary(visual_map)
    size = path.stat().st_size
    length = float(summary["route_length_m"])  # type: ignore[arg-type]
    summary["file_size_bytes"] = size
    summary["mb_per_100_m"] = size / 1e6 / length * 100.0 if length > 0 else None
    summary["T_align_translation_m"] = float(np.linalg.norm(visual_map.T_align[:3, 3]))
    summary["T_align_rotation_deg"] = math.degrees(rotation_angle(visual_map.T_align[:3, :3]))
    events = visual_map.build_events
    if as_json:
        summary["build_events"] = [asdict(e) for e in events]
        click.echo(json.dumps(summary, indent=2))
        return
    summary["build_events"] = len(events)
    table = Table(title=str(path), show_header=False)
    table.add_column("field")
    table.add_column("value")
    for key, value in summary.items():
        text = f"{value:.3f}" if isinstance(value, float) else str(value)
        table.add_row(key, text)
    console = Console(soft_wrap=True)
    console.print(table)
    console.print(f"build events: {event_counts(events)}", markup=False)
    for item in events:
        console.print(item.line(), markup=False, highlight=False)
