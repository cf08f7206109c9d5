"""Mapping through lost tracking: a map of submaps, merged where a place is recognised.

ORB-SLAM3's Atlas idea on top of :class:`~robotstack.localizers.visual.mapping.Mapper`:

1. Frames go to the current submap's mapper. When it cannot place a frame
   (:class:`TrackingLostError`), the submap is closed (its map finished) and the event logged.
2. The frame is relocalized from scratch in every closed submap (a
   :class:`~robotstack.localizers.visual.localizer.VisualLocalizer` each: place recognition,
   PnP, refinement, its refusal of ambiguous places). Either way a new submap starts at the
   frame, in its own frame (its first keyframe's base_link): a placement found is logged
   ("relocalized") and is the new submap's first piece of evidence of where it lies, not a
   pose it is built on.
3. Every new keyframe of the current submap is relocalized the same way in the closed submaps
   it is not linked to yet, and so is every frame after one that was placed (near a known
   place the evidence comes frame by frame: keyframes alone are often too far apart for it;
   away from one, only keyframes pay for the search). A placement of frame ``k`` (base_link
   pose ``T_j_k`` in submap ``j``, ``T_i_k`` in submap ``i``) proposes
   ``T_i_j = T_i_k · T_j_k⁻¹``; ``link_placements`` proposals that agree (the positions and
   headings they predict for each other's frames within
   ``link_tolerance_m``/``link_tolerance_rad``) link ``j`` into ``i`` with their mean, and the
   merge is logged with its evidence (keyframes, inliers, residual).
4. :meth:`Atlas.finish` closes the last submap and merges every group of linked submaps into
   one :class:`VisualMap` in the frame of its earliest submap (keyframes in driving order,
   points renumbered, covisibility recomputed; no point is shared between submaps).
   A group that never linked to the others is returned as a separate map, not glued on by a
   guess; a lone submap with fewer than ``min_submap_keyframes`` keyframes (a glimpse of
   something else) is dropped, and that is logged too.

Every lost frame, relocalization, submap, placement, merge, drop and separate map is a
:class:`BuildEvent`, in the order it happened, stored in every map the build returns; so is
every frame the wheel odometry bridged (``bridge``: a frame vision could not place, which the
mapper placed by the odometry's prediction, :class:`TrackResult` ``method == "odometry"``).
With ``AtlasConfig(new_submaps=False)`` a lost frame stops the build instead
(:class:`TrackingLostError`, as :func:`~robotstack.localizers.visual.mapping.build_map`).

Frames: ``T_map_cam`` (camera optical → map) and base_link poses ``T_map_base = T_map_cam ·
T_base_cam⁻¹`` as in :mod:`.model`; a submap's poses are in its own frame until merged.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from robotstack.errors import InputError
from robotstack.geometry import Pose2D
from robotstack.localizers.visual.align import apply_alignment
from robotstack.localizers.visual.geometry3d import Matrix4, invert_pose, make_pose, rotation_angle
from robotstack.localizers.visual.localizer import (
    STEREO_FEATURES,
    LocalizerConfig,
    VisualLocalizer,
)
from robotstack.localizers.visual.mapping import (
    Mapper,
    MapperConfig,
    TrackingLostError,
    TrackResult,
    with_odometry,
)
from robotstack.localizers.visual.model import BuildEvent, StereoFeatures, VisualMap
from robotstack.localizers.visual.posed_map import covisibility_edges
from robotstack.ranges import COUNT, POSITIVE, check_fields
from robotstack.stereo import StereoCalibration
from robotstack.tum import Trajectory

#: The range of each numeric field.
_RANGES = {
    "link_placements": COUNT,
    "link_tolerance_m": POSITIVE,
    "link_tolerance_rad": POSITIVE,
    "min_submap_keyframes": COUNT,
}


@dataclass(frozen=True)
class AtlasConfig:
    """Settings of the :class:`Atlas` (metres, radians).

    - ``link_placements``: agreeing keyframe placements that link a submap into another.
    - ``link_tolerance_m``/``link_tolerance_rad``: agreement of two placements (the position and
      heading each predicts for the other's keyframe).
    - ``min_submap_keyframes``: a submap that links to nothing and has fewer keyframes is
      dropped (logged), not kept as a map.
    - ``localizer``: settings of the relocalization in closed submaps (default
      :class:`LocalizerConfig`).
    - ``new_submaps``: a frame the current submap cannot place starts a new submap; ``False``:
      it raises :class:`TrackingLostError` (the build stops, as ``build_map``'s).
    """

    link_placements: int = 3
    link_tolerance_m: float = 0.3
    link_tolerance_rad: float = 0.1
    min_submap_keyframes: int = 3
    localizer: LocalizerConfig | None = None
    new_submaps: bool = True

    def __post_init__(self) -> None:
        check_fields(self, _RANGES)


@dataclass(frozen=True)
class Placement:
    """Keyframe ``sequence`` of submap ``submap`` relocalized in closed submap ``target``:
    its base_link poses in both (4x4) and the relocalization's inliers."""

    submap: int
    target: int
    sequence: int
    stamp_ns: int
    T_submap_base: Matrix4
    T_target_base: Matrix4
    n_inliers: int

    @property
    def T_target_submap(self) -> Matrix4:
        """The transform this placement proposes (target frame ← submap frame)."""
        return np.asarray(self.T_target_base @ invert_pose(self.T_submap_base))


@dataclass(frozen=True)
class Link:
    """Submap ``submap`` lies in submap ``target``'s frame by ``T_target_submap`` (4x4), from
    ``placements``; ``rms_m``: RMS position disagreement of the placements under it."""

    submap: int
    target: int
    T_target_submap: Matrix4
    placements: tuple[Placement, ...]
    rms_m: float


@dataclass(frozen=True)
class AtlasMap:
    """One map of the build: linked submaps ``submaps`` merged into the frame of the first;
    ``T_map_submap[s]`` (4x4) maps submap ``s``'s frame into it."""

    visual_map: VisualMap
    submaps: tuple[int, ...]
    T_map_submap: dict[int, Matrix4]


@dataclass
class _Submap:
    id: int
    mapper: Mapper
    first_sequence: int
    last_sequence: int = -1
    visual_map: VisualMap | None = None
    localizer: VisualLocalizer | None = None
    placements: list[Placement] = field(default_factory=list)
    streak: bool = False


class _Groups:
    """Union-find over submap ids (which submaps are linked, directly or through others)."""

    def __init__(self) -> None:
        self._parent: list[int] = []

    def add(self) -> None:
        self._parent.append(len(self._parent))

    def root(self, i: int) -> int:
        while self._parent[i] != i:
            self._parent[i] = self._parent[self._parent[i]]
            i = self._parent[i]
        return i

    def join(self, a: int, b: int) -> None:
        ra, rb = self.root(a), self.root(b)
        self._parent[max(ra, rb)] = min(ra, rb)


class Atlas:
    """Streaming mapper of submaps (see the module docstring): feed frames with :meth:`add`,
    get the maps with :meth:`finish`.

    Arguments as :class:`Mapper`'s (``start_pose`` applies to the first submap only; later
    submaps start in their own frame); ``on_event`` is called with every :class:`BuildEvent`
    as it happens (logs).
    """

    def __init__(
        self,
        *,
        calibration: StereoCalibration,
        T_base_cam: NDArray[np.float64],
        condition: str,
        start_pose: Pose2D | None = None,
        config: MapperConfig | None = None,
        atlas_config: AtlasConfig | None = None,
        on_event: Callable[[BuildEvent], None] | None = None,
    ) -> None:
        self.calibration = calibration
        self.T_base_cam = np.asarray(T_base_cam, dtype=np.float64)
        self.condition = condition
        self.config = config or MapperConfig()
        self.atlas_config = atlas_config or AtlasConfig()
        self._on_event = on_event
        self._events: list[BuildEvent] = []
        self._submaps: list[_Submap] = []
        self._links: list[Link] = []
        self._groups = _Groups()
        self._start_pose = start_pose
        self._finished = False

    @property
    def events(self) -> tuple[BuildEvent, ...]:
        """Every event so far, in order."""
        return tuple(self._events)

    @property
    def links(self) -> tuple[Link, ...]:
        """The links made so far."""
        return tuple(self._links)

    @property
    def current_submap(self) -> int:
        """Id of the submap the last frame went to (0 before any frame)."""
        return self._submaps[-1].id if self._submaps else 0

    def add(self, features: StereoFeatures, T_odom_base: Matrix4 | None = None) -> TrackResult:
        """Map one frame; a frame the current submap cannot place starts a new one (logged;
        with ``new_submaps=False`` it raises :class:`TrackingLostError`), an odometry bridge is
        logged.

        ``T_odom_base``: as :meth:`Mapper.add`. Returns the frame's :class:`TrackResult` in the
        frame of :attr:`current_submap`.
        """
        if self._finished:
            raise InputError("the atlas is finished", source=f"frame {features.sequence}")
        if not self._submaps:
            self._start(features, self._start_pose)
        current = self._submaps[-1]
        try:
            result = current.mapper.add(features, T_odom_base)
        except TrackingLostError as exc:
            if not self.atlas_config.new_submaps:
                raise
            found = self._lose(current, features, exc)
            current = self._start(features, None)
            result = current.mapper.add(features, T_odom_base)  # a new mapper never loses track
            if result.keyframe:
                self._record(current, features, result, found)
        else:
            if result.method == "odometry":
                self._emit(
                    "bridge",
                    features.sequence,
                    features.stamp_ns,
                    (current.id, -1),
                    f"vision could not place it ({result.n_inliers} inliers); bridged by wheel "
                    f"odometry in submap {current.id}{', new keyframe' if result.keyframe else ''}",
                )
            tracked = result.method != "init"  # an init result without keyframe is not placed
            if len(self._submaps) > 1 and (result.keyframe or (current.streak and tracked)):
                self._record(current, features, result, self._relocalize(current, features))
        current.last_sequence = features.sequence
        return result

    def finish(self) -> list[AtlasMap]:
        """Close the last submap and merge the linked ones: the maps, largest first (by
        keyframes), each carrying the whole event log."""
        if self._finished:
            raise InputError("the atlas is finished", source="atlas")
        self._finished = True
        if not self._submaps:
            raise InputError("no frames", source="mapper")
        last = self._submaps[-1]
        if last.mapper.n_keyframes:
            self._close(last)
        elif last.id > 0:
            self._emit(
                "dropped",
                last.first_sequence,
                -1,
                (last.id, -1),
                f"submap {last.id} (frames {last.first_sequence}-{last.last_sequence}): no "
                "frame had enough stereo depth to start it",
            )
        closed = [s for s in self._submaps if s.visual_map is not None]
        if not closed:
            raise InputError("no frame had enough stereo depth to start a map", source="mapper")
        groups: dict[int, list[_Submap]] = {}
        for s in closed:
            groups.setdefault(self._groups.root(s.id), []).append(s)
        kept: list[list[_Submap]] = []
        for members in groups.values():
            n_kf = sum(_keyframes(s) for s in members)
            if len(members) == 1 and n_kf < self.atlas_config.min_submap_keyframes:
                s = members[0]
                self._emit(
                    "dropped",
                    s.first_sequence,
                    -1,
                    (s.id, -1),
                    f"submap {s.id} (frames {s.first_sequence}-{s.last_sequence}, {n_kf} "
                    f"keyframes) links to no other and is below "
                    f"{self.atlas_config.min_submap_keyframes} keyframes: dropped",
                )
                continue
            kept.append(members)
        if not kept:
            raise InputError(
                f"every submap is below {self.atlas_config.min_submap_keyframes} keyframes and "
                "links to no other: no map",
                source="mapper",
            )
        kept.sort(key=lambda members: -sum(_keyframes(s) for s in members))
        for members in kept[1:]:
            ids = ", ".join(str(s.id) for s in members)
            self._emit(
                "separate",
                members[0].first_sequence,
                -1,
                (members[0].id, kept[0][0].id),
                f"submaps {ids} ({sum(_keyframes(s) for s in members)} keyframes, frames "
                f"{members[0].first_sequence}-{members[-1].last_sequence}) share no recognised "
                f"place with the main map (submap {kept[0][0].id}): kept as a separate map",
            )
        return [self._merge(members) for members in kept]

    # ------------------------------------------------------------------ submaps

    def _start(self, features: StereoFeatures, start_pose: Pose2D | None) -> _Submap:
        submap = _Submap(
            id=len(self._submaps),
            mapper=Mapper(
                calibration=self.calibration,
                T_base_cam=self.T_base_cam,
                condition=self.condition,
                start_pose=start_pose,
                config=self.config,
            ),
            first_sequence=features.sequence,
        )
        self._submaps.append(submap)
        self._groups.add()
        if submap.id > 0:
            self._emit(
                "submap",
                features.sequence,
                features.stamp_ns,
                (submap.id, -1),
                f"submap {submap.id} started in its own frame",
            )
        return submap

    def _close(self, submap: _Submap) -> None:
        submap.visual_map = submap.mapper.finish()
        submap.localizer = VisualLocalizer(
            submap.visual_map,
            name=f"submap{submap.id}",
            config=self.atlas_config.localizer,
            camera_mount=self.T_base_cam,
        )

    def _lose(
        self, submap: _Submap, features: StereoFeatures, exc: TrackingLostError
    ) -> list[tuple[int, Matrix4, int]]:
        """Close the submap, log it, relocalize the frame in every closed submap (logged)."""
        self._close(submap)
        self._emit(
            "lost",
            features.sequence,
            features.stamp_ns,
            (submap.id, -1),
            f"submap {submap.id} lost track ({str(exc).removeprefix(f'{exc.source}: ')}); "
            f"closed with "
            f"{_keyframes(submap)} keyframes (frames {submap.first_sequence}-"
            f"{submap.last_sequence})",
        )
        found = self._relocalize(None, features)
        for target, _, inliers in found:
            self._emit(
                "relocalized",
                features.sequence,
                features.stamp_ns,
                (len(self._submaps), target),
                f"relocalized in submap {target} ({inliers} inliers)",
            )
        return found

    def _relocalize(
        self, submap: _Submap | None, features: StereoFeatures
    ) -> list[tuple[int, Matrix4, int]]:
        """``(target, T_target_base, inliers)`` for each closed submap not linked to
        ``submap`` that places the frame from scratch."""
        found = []
        for target in self._submaps:
            if target.localizer is None:
                continue
            if submap is not None and self._groups.root(target.id) == self._groups.root(submap.id):
                continue
            target.localizer.reset()
            estimate = target.localizer.update(features.stamp_ns, {STEREO_FEATURES: features})
            if estimate.ok and target.localizer.T_map_base is not None:
                found.append(
                    (target.id, target.localizer.T_map_base.copy(), round(estimate.quality or 0.0))
                )
        return found

    def _record(
        self,
        submap: _Submap,
        features: StereoFeatures,
        result: TrackResult,
        found: list[tuple[int, Matrix4, int]],
    ) -> None:
        """Keep the placements of a frame and link where enough of them agree."""
        submap.streak = bool(found)
        T_submap_base = np.asarray(result.T_map_cam @ invert_pose(self.T_base_cam))
        for target, T_target_base, inliers in found:
            if self._groups.root(target) == self._groups.root(submap.id):
                continue  # linked by an earlier placement of this same frame
            placement = Placement(
                submap.id,
                target,
                features.sequence,
                features.stamp_ns,
                T_submap_base,
                T_target_base,
                inliers,
            )
            submap.placements.append(placement)
            self._emit(
                "placed",
                features.sequence,
                features.stamp_ns,
                (submap.id, target),
                f"frame of submap {submap.id} placed in submap {target} ({inliers} inliers)",
            )
            self._try_link(submap, target)

    def _try_link(self, submap: _Submap, target: int) -> None:
        c = self.atlas_config
        candidates = [p for p in submap.placements if p.target == target]
        best: list[Placement] = []
        for hypothesis in candidates:
            agreeing = [
                p for p in candidates if _agrees(_disagreement(hypothesis.T_target_submap, p), c)
            ]
            if len(agreeing) > len(best):
                best = agreeing
        if len(best) < c.link_placements:
            return
        T = _mean_transform([p.T_target_submap for p in best])
        residuals = np.array([_disagreement(T, p)[0] for p in best])
        rms = float(np.sqrt(np.mean(residuals**2)))
        link = Link(submap.id, target, T, tuple(best), rms)
        self._links.append(link)
        self._groups.join(submap.id, target)
        frames = ", ".join(str(p.sequence) for p in best)
        inliers = ", ".join(str(p.n_inliers) for p in best)
        last = best[-1]
        self._emit(
            "merge",
            last.sequence,
            last.stamp_ns,
            (submap.id, target),
            f"submap {submap.id} merged into submap {target}: frames {frames} placed "
            f"consistently ({inliers} inliers), RMS {rms:.3f} m, transform |t| "
            f"{np.linalg.norm(T[:3, 3]):.2f} m, {math.degrees(rotation_angle(T[:3, :3])):.1f}°",
        )

    def _emit(
        self, kind: str, sequence: int, stamp_ns: int, submaps: tuple[int, int], detail: str
    ) -> None:
        """Log an event; ``submaps``: the one it concerns and the other one (-1: none)."""
        event = BuildEvent(kind, sequence, stamp_ns, submaps[0], submaps[1], detail)
        self._events.append(event)
        if self._on_event is not None:
            self._on_event(event)

    # ------------------------------------------------------------------ merging

    def _merge(self, members: list[_Submap]) -> AtlasMap:
        """Merge linked submaps into the frame of the first (the chain of links is a tree:
        a submap only links to submaps it is not already linked to)."""
        root = members[0].id
        T_root: dict[int, Matrix4] = {root: np.eye(4)}
        pending = [link for link in self._links if self._groups.root(link.submap) == root]
        while pending:
            for link in list(pending):
                if link.target in T_root:
                    T_root[link.submap] = T_root[link.target] @ link.T_target_submap
                elif link.submap in T_root:
                    T_root[link.target] = T_root[link.submap] @ invert_pose(link.T_target_submap)
                else:
                    continue
                pending.remove(link)
        maps = []
        for s in members:
            assert s.visual_map is not None
            moved = apply_alignment(s.visual_map, T_root[s.id], "")
            maps.append(replace(moved, T_align=np.eye(4)))
        merged = replace(concatenate_maps(maps), build_events=self.events)
        return AtlasMap(merged, tuple(s.id for s in members), T_root)


def _keyframes(submap: _Submap) -> int:
    return submap.visual_map.n_keyframes if submap.visual_map is not None else 0


def _agrees(disagreement: tuple[float, float], config: AtlasConfig) -> bool:
    position_m, rotation_rad = disagreement
    return position_m <= config.link_tolerance_m and rotation_rad <= config.link_tolerance_rad


def _disagreement(T_target_submap: Matrix4, placement: Placement) -> tuple[float, float]:
    """Position (m) and rotation (rad) by which ``T_target_submap`` misses a placement."""
    predicted = T_target_submap @ placement.T_submap_base
    position = float(np.linalg.norm(predicted[:3, 3] - placement.T_target_base[:3, 3]))
    rotation = rotation_angle(predicted[:3, :3].T @ placement.T_target_base[:3, :3])
    return position, rotation


def _mean_transform(transforms: list[Matrix4]) -> Matrix4:
    """Rigid mean: chordal mean rotation, mean translation."""
    stack = np.asarray(transforms)
    rotation = Rotation.from_matrix(stack[:, :3, :3]).mean().as_matrix()
    return make_pose(rotation, stack[:, :3, 3].mean(axis=0))


def concatenate_maps(maps: list[VisualMap]) -> VisualMap:
    """One map of several in the same frame, sharing no points (keyframes in the given order,
    which must be driving order; points renumbered; covisibility recomputed). Calibration,
    mount, scale factor, condition and alignment are the first map's."""
    first = maps[0]
    kp_offsets = np.cumsum([0] + [len(m.kp_px) for m in maps])
    pt_offsets = np.cumsum([0] + [m.n_points for m in maps])
    kf_offsets = np.concatenate(
        [maps[0].kf_offsets[:1]] + [m.kf_offsets[1:] + kp_offsets[i] for i, m in enumerate(maps)]
    ).astype(np.int64)
    kp_point = np.concatenate(
        [np.where(m.kp_point >= 0, m.kp_point + pt_offsets[i], -1) for i, m in enumerate(maps)]
    ).astype(np.int32)

    def cat(name: str) -> NDArray[Any]:
        return np.concatenate([getattr(m, name) for m in maps])

    return replace(
        first,
        kf_stamps_ns=cat("kf_stamps_ns"),
        kf_T_map_cam=cat("kf_T_map_cam"),
        kf_offsets=kf_offsets,
        kp_px=cat("kp_px"),
        kp_octave=cat("kp_octave"),
        kp_depth_m=cat("kp_depth_m"),
        kp_desc=cat("kp_desc"),
        kp_point=kp_point,
        pt_xyz=cat("pt_xyz"),
        pt_desc=cat("pt_desc"),
        pt_normal=cat("pt_normal"),
        pt_min_dist_m=cat("pt_min_dist_m"),
        pt_max_dist_m=cat("pt_max_dist_m"),
        pt_n_obs=cat("pt_n_obs"),
        covisibility=covisibility_edges(kf_offsets, kp_point, int(pt_offsets[-1])),
        reference_line=cat("reference_line"),
    )


def build_atlas(
    features: Iterable[StereoFeatures],
    *,
    calibration: StereoCalibration,
    T_base_cam: NDArray[np.float64],
    condition: str,
    start_pose: Pose2D | None = None,
    odometry: Trajectory | None = None,
    config: MapperConfig | None = None,
    atlas_config: AtlasConfig | None = None,
    on_frame: Callable[[TrackResult, int], None] | None = None,
    on_event: Callable[[BuildEvent], None] | None = None,
) -> list[AtlasMap]:
    """:func:`~robotstack.localizers.visual.mapping.build_map` through an :class:`Atlas`:
    the maps, largest first. ``on_frame`` gets each frame's result and its submap id."""
    atlas = Atlas(
        calibration=calibration,
        T_base_cam=T_base_cam,
        condition=condition,
        start_pose=start_pose,
        config=config,
        atlas_config=atlas_config,
        on_event=on_event,
    )
    for f, T_odom_base in with_odometry(features, odometry):
        result = atlas.add(f, T_odom_base)
        if on_frame is not None:
            on_frame(result, atlas.current_submap)
    return atlas.finish()
