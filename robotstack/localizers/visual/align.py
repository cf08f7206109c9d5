"""Map alignment: bring a map built under one condition into the frame of a reference map.

The map selector compares absolute poses from several maps, so all maps must share one frame.
:func:`align_map` registers a map to a reference in three steps:

1. **Relocalize** each of the map's keyframes in the reference: the keyframe's stored features
   (keypoints, octaves, descriptors, stereo depth) go through the reference map's
   :class:`~robotstack.localizers.visual.localizer.VisualLocalizer` from a lost state, i.e. place
   recognition (LSH descriptor voting over the reference keyframes) + PnP RANSAC + refinement,
   with its refusal of ambiguous places. Keyframes whose appearance changed too much simply fail.
2. **Fit** a rigid transform ``T_align`` (reference map frame ← map frame) to the pairs of
   base_link poses (the map's keyframe pose, the relocalized pose), robustly: RANSAC over the
   keyframe correspondences (each relocalized keyframe is a full hypothesis; inliers agree within
   ``inlier_m`` and ``inlier_rad``), then a least-squares refit (Kabsch/Umeyama without scale) of
   the positions of the inliers.
3. **Check** that the data supports it, else raise :class:`AlignmentError`: enough relocalized
   keyframes and inliers, small residuals, and geometry that fixes the transform.

Models: ``"se3"`` (default) fits a full 3D rotation from positions alone, so the inlier positions
must not lie on a line (RMS distance from their best-fit line at least ``min_spread_m``): a
straight corridor cannot fix the roll about its own axis. ``"planar"`` fits yaw about +z and a
3D translation (SE(2) + z): right for maps of one floor, whose frames are both level base_link
frames, and it needs only positions spread ``min_spread_m`` along some direction, so a straight
route is enough.

:func:`apply_alignment` moves keyframes, points, normals and the reference line by ``T_align``
and records it in the map (``T_align`` composed onto the map's previous one, ``aligned_to``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from robotstack.errors import ConfigError, InputError
from robotstack.evaluation import fit_rigid
from robotstack.geometry import Pose2D
from robotstack.localizers.visual.geometry3d import (
    Matrix4,
    invert_pose,
    make_pose,
    rotation_angle,
    transform_points,
)
from robotstack.localizers.visual.localizer import (
    STEREO_FEATURES,
    LocalizerConfig,
    VisualLocalizer,
)
from robotstack.localizers.visual.model import StereoFeatures, VisualMap
from robotstack.ranges import COUNT, POSITIVE, Range, check_fields

MODELS = ("se3", "planar")


class AlignmentError(InputError):
    """The data does not support an alignment (too few matches, large residuals, degenerate)."""


#: The range of each numeric field.
_RANGES = {
    "min_relocalized": Range(3, integer=True),
    "min_inliers": Range(3, integer=True),
    "min_inlier_ratio": Range(0.0, 1.0, low_open=True),
    "inlier_m": POSITIVE,
    "inlier_rad": POSITIVE,
    "max_rms_m": POSITIVE,
    "max_residual_m": POSITIVE,
    "min_spread_m": POSITIVE,
    "ransac_iterations": COUNT,
}


@dataclass(frozen=True)
class AlignmentConfig:
    """Settings of :func:`align_map` (metres, radians).

    - ``model``: ``"se3"`` or ``"planar"`` (see the module docstring).
    - ``min_relocalized``: keyframes that must relocalize in the reference.
    - ``min_inliers`` / ``min_inlier_ratio``: RANSAC inliers needed, in number and as a fraction
      of the relocalized keyframes.
    - ``inlier_m`` / ``inlier_rad``: agreement of a keyframe with a hypothesis.
    - ``max_rms_m`` / ``max_residual_m``: largest accepted RMS / largest position residual of the
      inliers after the refit.
    - ``min_spread_m``: geometry test (RMS distance from the best-fit line for se3, from the
      centroid for planar).
    - ``ransac_iterations``, ``seed``: hypotheses tried (at most one per keyframe), sampling seed.
    """

    model: str = "se3"
    min_relocalized: int = 5
    min_inliers: int = 5
    min_inlier_ratio: float = 0.5
    inlier_m: float = 0.3
    inlier_rad: float = 0.1
    max_rms_m: float = 0.15
    max_residual_m: float = 0.4
    min_spread_m: float = 0.3
    ransac_iterations: int = 200
    seed: int = 0

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise ConfigError(
                f"unknown model {self.model!r} (known: {', '.join(MODELS)})", field="model"
            )
        check_fields(self, _RANGES)


@dataclass(frozen=True)
class AlignmentResult:
    """An accepted alignment of a map to a reference.

    ``T_align`` (4x4): reference map frame ← map frame. ``keyframes``: indices of the relocalized
    keyframes; ``inliers``: which of them the fit used; ``residuals_m``: their position residuals
    (m) after the fit. ``rms_m``/``max_m``: RMS / largest inlier residual; ``rotation_rms_rad``:
    RMS rotation disagreement of the inliers; ``spread_m``: the geometry figure tested;
    ``n_seeded``: relocalized keyframes that were tracked from the guess (0 without one).
    """

    T_align: Matrix4
    model: str
    n_keyframes: int
    keyframes: NDArray[np.intp]
    inliers: NDArray[np.bool_]
    residuals_m: NDArray[np.float64]
    rms_m: float
    max_m: float
    rotation_rms_rad: float
    spread_m: float
    n_seeded: int = 0

    @property
    def n_relocalized(self) -> int:
        """Keyframes relocalized in the reference."""
        return len(self.keyframes)

    @property
    def n_inliers(self) -> int:
        """Keyframes the fit used."""
        return int(np.count_nonzero(self.inliers))

    @property
    def inlier_ratio(self) -> float:
        """Inliers over relocalized keyframes."""
        return self.n_inliers / max(self.n_relocalized, 1)

    @property
    def translation_m(self) -> float:
        """Length of ``T_align``'s translation (m)."""
        return float(np.linalg.norm(self.T_align[:3, 3]))

    @property
    def rotation_rad(self) -> float:
        """Angle of ``T_align``'s rotation (rad)."""
        return rotation_angle(self.T_align[:3, :3])


def keyframe_features(visual_map: VisualMap, k: int) -> StereoFeatures:
    """The stored features of keyframe ``k`` as :class:`StereoFeatures` (right-image x from the
    stored stereo depth, NaN where there is none)."""
    rows = visual_map.keyframe_slice(k)
    calib = visual_map.calibration
    depth = visual_map.kp_depth_m[rows]
    px = visual_map.kp_px[rows]
    with np.errstate(divide="ignore", invalid="ignore"):
        right = (px[:, 0] - calib.fx * calib.baseline_m / depth).astype(np.float32)
    return StereoFeatures(
        stamp_ns=int(visual_map.kf_stamps_ns[k]),
        sequence=k,
        calibration=calib,
        keypoints_px=px,
        octaves=visual_map.kp_octave[rows],
        descriptors=visual_map.kp_desc[rows],
        right_x_px=right,
        depth_m=depth,
        scale_factor=visual_map.scale_factor,
    )


def keyframe_base_poses(visual_map: VisualMap) -> NDArray[np.float64]:
    """(K, 4, 4) base_link poses of the keyframes in the map frame."""
    return np.asarray(visual_map.kf_T_map_cam @ invert_pose(visual_map.T_base_cam))


def relocalize_keyframes(
    visual_map: VisualMap,
    reference: VisualMap,
    *,
    localizer_config: LocalizerConfig | None = None,
    guess: Matrix4 | None = None,
) -> tuple[NDArray[np.intp], NDArray[np.float64], NDArray[np.bool_]]:
    """Relocalize every keyframe of ``visual_map`` in ``reference`` independently.

    With ``guess`` (reference map frame ← map frame), a keyframe that place recognition cannot
    relocalize is tracked in the reference from its guessed pose (``guess`` times its pose in
    the map: the localizer's tracking from a known pose, with its checks).

    Returns the indices of the keyframes that relocalized, their (N, 4, 4) base_link poses in
    the reference map frame (the map's own camera mount applied) and which of them came from
    the guess.
    """
    a, b = visual_map.calibration, reference.calibration
    if (a.width, a.height) != (b.width, b.height) or not math.isclose(a.fx, b.fx, rel_tol=0.01):
        raise AlignmentError(
            f"the maps were built with different cameras ({a.width}x{a.height}, fx {a.fx:.1f} "
            f"vs {b.width}x{b.height}, fx {b.fx:.1f}): keyframes cannot be relocalized",
            field="calibration",
        )
    localizer = VisualLocalizer(
        reference, name="align", config=localizer_config, camera_mount=visual_map.T_base_cam
    )
    found: list[int] = []
    poses: list[NDArray[np.float64]] = []
    seeded: list[bool] = []
    guessed = None if guess is None else guess @ keyframe_base_poses(visual_map)
    for k in range(visual_map.n_keyframes):
        features = keyframe_features(visual_map, k)
        starts = [None] if guessed is None else [None, _planar_pose(guessed[k])]
        for start in starts:
            localizer.reset(start)
            estimate = localizer.update(features.stamp_ns, {STEREO_FEATURES: features})
            if estimate.ok and localizer.T_map_base is not None:
                found.append(k)
                poses.append(localizer.T_map_base.copy())
                seeded.append(start is not None)
                break
    return (
        np.asarray(found, dtype=np.intp),
        np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4),
        np.asarray(seeded, dtype=bool),
    )


def _planar_pose(T: Matrix4) -> Pose2D:
    """The planar (x, y, yaw) part of a base_link pose."""
    return Pose2D(float(T[0, 3]), float(T[1, 3]), math.atan2(T[1, 0], T[0, 0]))


def _project_planar(T: Matrix4) -> Matrix4:
    """Nearest yaw-only rotation, translation kept."""
    yaw = math.atan2(T[1, 0] - T[0, 1], T[0, 0] + T[1, 1])
    c, s = math.cos(yaw), math.sin(yaw)
    return make_pose(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), T[:3, 3])


def _refit(source: NDArray[np.float64], target: NDArray[np.float64], model: str) -> Matrix4:
    """Least-squares rigid fit ``target ≈ T @ source`` of (N, 3) positions."""
    if model == "planar":
        rot2, t2 = fit_rigid(source[:, :2], target[:, :2])
        rotation = np.eye(3)
        rotation[:2, :2] = rot2
        dz = float(np.mean(target[:, 2] - source[:, 2]))
        return make_pose(rotation, np.array([t2[0], t2[1], dz]))
    rotation, t = fit_rigid(source, target)
    return make_pose(rotation, t)


def _spread(positions: NDArray[np.float64], model: str) -> float:
    """se3: RMS distance from the best-fit line; planar: RMS distance from the centroid (xy)."""
    if model == "planar":
        centred = positions[:, :2] - positions[:, :2].mean(axis=0)
        return float(np.sqrt(np.mean(np.sum(centred**2, axis=1))))
    centred = positions - positions.mean(axis=0)
    singular = np.linalg.svd(centred, compute_uv=False)
    return float(math.hypot(*singular[1:]) / math.sqrt(len(positions)))


def _agreement(
    T: Matrix4, source: NDArray[np.float64], target: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Position (m) and rotation (rad) disagreement of each pose pair under ``T``."""
    moved = T @ source
    pos = np.linalg.norm(moved[:, :3, 3] - target[:, :3, 3], axis=1)
    rot = np.array(
        [rotation_angle(m[:3, :3].T @ t[:3, :3]) for m, t in zip(moved, target, strict=True)]
    )
    return pos, rot


def fit_alignment(
    source: NDArray[np.float64],
    target: NDArray[np.float64],
    config: AlignmentConfig,
) -> tuple[Matrix4, NDArray[np.bool_]]:
    """Robust fit of ``T`` with ``target_i ≈ T @ source_i`` over (N, 4, 4) base_link pose pairs;
    returns ``T`` and the inlier mask (see the module docstring). No acceptance checks."""
    n = len(source)
    rng = np.random.default_rng(config.seed)
    order = rng.permutation(n)[: config.ransac_iterations]
    best_inliers = np.zeros(n, dtype=bool)
    best_score = math.inf
    for i in order:
        T = target[i] @ invert_pose(source[i])
        if config.model == "planar":
            T = _project_planar(T)
        pos, rot = _agreement(T, source, target)
        inliers = (pos < config.inlier_m) & (rot < config.inlier_rad)
        score = -int(inliers.sum()) + float(np.mean(pos[inliers])) / config.inlier_m * 0.5
        if score < best_score:
            best_score, best_inliers = score, inliers
    if best_inliers.sum() < 2:
        return np.eye(4), best_inliers
    T = _refit(source[best_inliers, :3, 3], target[best_inliers, :3, 3], config.model)
    pos, rot = _agreement(T, source, target)
    inliers = (pos < config.inlier_m) & (rot < config.inlier_rad)
    if inliers.sum() >= best_inliers.sum():
        T = _refit(source[inliers, :3, 3], target[inliers, :3, 3], config.model)
        best_inliers = inliers
    return T, best_inliers


def align_map(
    visual_map: VisualMap,
    reference: VisualMap,
    *,
    config: AlignmentConfig | None = None,
    localizer_config: LocalizerConfig | None = None,
    source: str = "map",
    guess: Matrix4 | None = None,
) -> AlignmentResult:
    """Register ``visual_map`` to ``reference`` (see the module docstring).

    ``guess``: an approximate ``T_align`` (e.g. the identity for maps built from the same known
    start pose with odometry): keyframes place recognition misses are tracked from it
    (:func:`relocalize_keyframes`); the fit and its checks are the same.
    Raises :class:`AlignmentError` (naming ``source``) when the alignment is not supported.
    """
    c = config or AlignmentConfig()
    n_kf = visual_map.n_keyframes
    keyframes, in_reference, seeded = relocalize_keyframes(
        visual_map, reference, localizer_config=localizer_config, guess=guess
    )

    def refuse(message: str) -> AlignmentError:
        return AlignmentError(message, source=source)

    if len(keyframes) < c.min_relocalized:
        raise refuse(
            f"only {len(keyframes)} of {n_kf} keyframes relocalized in the reference "
            f"(need {c.min_relocalized}): the maps do not overlap or look too different"
        )
    in_map = keyframe_base_poses(visual_map)[keyframes]
    T, inliers = fit_alignment(in_map, in_reference, c)
    n_in = int(inliers.sum())
    if n_in < c.min_inliers or n_in < c.min_inlier_ratio * len(keyframes):
        raise refuse(
            f"only {n_in} of {len(keyframes)} relocalized keyframes agree on one transform "
            f"(need {c.min_inliers} and {c.min_inlier_ratio:.0%}): inconsistent relocalizations "
            "or a map that drifted"
        )
    positions = in_map[inliers, :3, 3]
    spread = _spread(positions, c.model)
    if spread < c.min_spread_m:
        what = (
            "lie on a line (a rotation about it is not fixed; try the planar model)"
            if c.model == "se3"
            else "are all at one place"
        )
        raise refuse(
            f"degenerate geometry: the {n_in} matched keyframe positions {what}: spread "
            f"{spread:.2f} m < {c.min_spread_m:.2f} m"
        )
    pos, rot = _agreement(T, in_map, in_reference)
    rms = float(np.sqrt(np.mean(pos[inliers] ** 2)))
    worst = float(np.max(pos[inliers]))
    if rms > c.max_rms_m or worst > c.max_residual_m:
        raise refuse(
            f"residuals too large after the fit: RMS {rms:.3f} m (max {c.max_rms_m} m), "
            f"largest {worst:.3f} m (max {c.max_residual_m} m)"
        )
    return AlignmentResult(
        T_align=T,
        model=c.model,
        n_keyframes=n_kf,
        keyframes=keyframes,
        inliers=inliers,
        residuals_m=pos,
        rms_m=rms,
        max_m=worst,
        rotation_rms_rad=float(np.sqrt(np.mean(rot[inliers] ** 2))),
        spread_m=spread,
        n_seeded=int(np.count_nonzero(seeded)),
    )


def apply_alignment(visual_map: VisualMap, T_align: Matrix4, reference_label: str) -> VisualMap:
    """A copy of the map moved into the reference frame by ``T_align`` (reference ← map)."""
    rotation = T_align[:3, :3]
    return replace(
        visual_map,
        kf_T_map_cam=np.asarray(T_align @ visual_map.kf_T_map_cam),
        pt_xyz=transform_points(T_align, visual_map.pt_xyz),
        pt_normal=(visual_map.pt_normal.astype(np.float64) @ rotation.T).astype(np.float32),
        reference_line=transform_points(T_align, visual_map.reference_line),
        T_align=T_align @ visual_map.T_align,
        aligned_to=reference_label,
    )
