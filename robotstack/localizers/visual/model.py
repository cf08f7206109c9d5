"""Data model shared by the visual front end, the mapper and the localizer.

Frames: every map's frame is the base_link frame (REP-103: x forward, y left, z up) of its first
keyframe, unless a start pose was given, then moved by the map's alignment transform into the
reference map's frame. Camera poses are stored as ``T_map_cam`` (4x4, camera optical frame
z forward / x right / y down → map). The base_link pose follows from the camera mount
``T_base_cam``: ``T_map_base = T_map_cam @ inv(T_base_cam)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from robotstack.geometry import wrap_angles
from robotstack.localizers.visual.keypoint_grid import KeypointGrid
from robotstack.stereo import StereoCalibration

#: Camera optical axes expressed in base_link axes (camera z → base x, x → -y, y → -z).
R_BASE_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def default_camera_mount(height_m: float = 0.0) -> NDArray[np.float64]:
    """``T_base_cam`` of a forward-looking camera at ``height_m`` above base_link."""
    mount = np.eye(4)
    mount[:3, :3] = R_BASE_OPTICAL
    mount[2, 3] = height_m
    return mount


@dataclass(frozen=True)
class StereoFeatures:
    """ORB features of one rectified stereo frame, extracted once and shared by every map.

    - ``keypoints_px``: (N, 2) float32 left-image pixel positions (x right, y down).
    - ``octaves``: (N,) int8 pyramid level of each keypoint (scale = scale_factor ** octave).
    - ``descriptors``: (N, 32) uint8 ORB descriptors.
    - ``right_x_px``: (N,) float32 sub-pixel x of the stereo match in the right image, NaN if none.
    - ``depth_m``: (N,) float32 depth from disparity (camera z, m), NaN if none or beyond the limit.
    - ``scale_factor``: pyramid scale factor (1.2); ``stamp_ns`` and ``sequence`` of the frame.
    - ``grid``: the keypoints binned for radius searches, built on first use and shared by
      every map's localizer.
    """

    stamp_ns: int
    sequence: int
    calibration: StereoCalibration
    keypoints_px: NDArray[np.float32]
    octaves: NDArray[np.int8]
    descriptors: NDArray[np.uint8]
    right_x_px: NDArray[np.float32]
    depth_m: NDArray[np.float32]
    scale_factor: float

    def __len__(self) -> int:
        return len(self.keypoints_px)

    @cached_property
    def grid(self) -> KeypointGrid:
        """The keypoints in a :class:`KeypointGrid` (built once per frame)."""
        return KeypointGrid(
            self.keypoints_px, self.octaves, self.calibration, scale_factor=self.scale_factor
        )


#: Kinds of :class:`BuildEvent` (see :mod:`robotstack.localizers.visual.atlas`; ``bridge``: a
#: frame vision could not place, placed by the wheel odometry).
EVENT_KINDS = (
    "lost",
    "relocalized",
    "submap",
    "placed",
    "merge",
    "dropped",
    "separate",
    "bridge",
)


@dataclass(frozen=True)
class BuildEvent:
    """One entry of a map build's log of bridges and submaps
    (:mod:`robotstack.localizers.visual.atlas`).

    ``kind``: one of :data:`EVENT_KINDS`; ``sequence``/``stamp_ns``: the frame it concerns (-1
    when none, e.g. a merge decided at the end); ``submap``: the submap it concerns; ``other``:
    the second submap (the one a frame was placed in, merged into), -1 when none; ``detail``: a
    one-line account with the evidence (inliers, residuals, keyframe counts).
    """

    kind: str
    sequence: int
    stamp_ns: int
    submap: int
    other: int
    detail: str

    def line(self) -> str:
        """The event as one log line."""
        frame = f"frame {self.sequence}: " if self.sequence >= 0 else ""
        return f"[{self.kind}] {frame}{self.detail}"


@dataclass
class VisualMap:
    """A visual sparse map: keyframes and map points (ORB-SLAM2 style).

    Keyframes (K of them), their keypoints concatenated (M in all, keyframe ``k`` owns rows
    ``kf_offsets[k]:kf_offsets[k+1]``):

    - ``kf_stamps_ns`` (K,) int64; ``kf_T_map_cam`` (K, 4, 4) float64 camera-to-map poses.
    - ``kf_offsets`` (K+1,) int64.
    - ``kp_px`` (M, 2) float32, ``kp_octave`` (M,) int8, ``kp_depth_m`` (M,) float32 (NaN: none),
      ``kp_desc`` (M, 32) uint8, ``kp_point`` (M,) int32 index of the observed map point or -1.

    Map points (P):

    - ``pt_xyz`` (P, 3) float64 position in the map frame (m); ``pt_desc`` (P, 32) uint8
      representative descriptor; ``pt_normal`` (P, 3) float32 mean unit viewing direction (map
      frame); ``pt_min_dist_m``/``pt_max_dist_m`` (P,) float32 scale-invariance distance range;
      ``pt_n_obs`` (P,) int32 number of keyframes observing it.

    Graph and metadata:

    - ``covisibility`` (E, 3) int32 rows ``(kf_i, kf_j, shared_points)`` with ``kf_i < kf_j``.
    - ``reference_line`` (K, 3) float64 base_link positions of the keyframes in the map frame,
      in driving order: the waypoint follower's line.
    - ``calibration``: rectified intrinsics the map was built with; ``T_base_cam`` (4, 4) camera
      mount; ``scale_factor`` ORB pyramid factor; ``condition`` label (free text, e.g. ``"1"``).
    - ``T_align`` (4, 4): the transform already applied to bring this map into the reference map's
      frame (identity for the reference itself); ``aligned_to``: the reference map's label or "".
    - ``build_events``: the build's log of lost frames, submaps and merges (empty for a build
      that never lost track).
    """

    kf_stamps_ns: NDArray[np.int64]
    kf_T_map_cam: NDArray[np.float64]
    kf_offsets: NDArray[np.int64]
    kp_px: NDArray[np.float32]
    kp_octave: NDArray[np.int8]
    kp_depth_m: NDArray[np.float32]
    kp_desc: NDArray[np.uint8]
    kp_point: NDArray[np.int32]
    pt_xyz: NDArray[np.float64]
    pt_desc: NDArray[np.uint8]
    pt_normal: NDArray[np.float32]
    pt_min_dist_m: NDArray[np.float32]
    pt_max_dist_m: NDArray[np.float32]
    pt_n_obs: NDArray[np.int32]
    covisibility: NDArray[np.int32]
    reference_line: NDArray[np.float64]
    calibration: StereoCalibration
    T_base_cam: NDArray[np.float64]
    scale_factor: float
    condition: str
    T_align: NDArray[np.float64]
    aligned_to: str = ""
    build_events: tuple[BuildEvent, ...] = ()

    @property
    def n_keyframes(self) -> int:
        """Number of keyframes."""
        return len(self.kf_stamps_ns)

    @property
    def n_points(self) -> int:
        """Number of map points."""
        return len(self.pt_xyz)

    def keyframe_slice(self, k: int) -> slice:
        """Rows of keyframe ``k`` in the concatenated keypoint arrays."""
        return slice(int(self.kf_offsets[k]), int(self.kf_offsets[k + 1]))

    def reference_poses(self) -> NDArray[np.float64]:
        """(K, 3) planar base_link poses ``x, y, yaw`` (map frame; m, rad in (-pi, pi]) of the
        keyframes in driving (stamp) order: ``T_map_base = kf_T_map_cam @ inv(T_base_cam)``, the
        yaw being the heading of base x projected onto the map's x-y plane."""
        order = np.argsort(self.kf_stamps_ns, kind="stable")
        T_map_base = self.kf_T_map_cam[order] @ np.linalg.inv(self.T_base_cam)
        yaw = wrap_angles(np.arctan2(T_map_base[:, 1, 0], T_map_base[:, 0, 0]))
        return np.column_stack((T_map_base[:, 0, 3], T_map_base[:, 1, 3], yaw))


def close_right_x(features: StereoFeatures) -> NDArray[np.float64]:
    """Right-image x of the keypoints whose stereo depth the front end trusts (NaN for the far
    ones): the one residual model of tracking and bundle adjustment, stereo where this is
    finite and monocular elsewhere. Far stereo matches seed point depths but are optimised as
    monocular observations, since their disparity is too small to be unbiased (it inflated
    KITTI's scale by 5 %; in the localizer, taking them as stereo cost KITTI's odd frames 0.036 →
    0.040 m)."""
    return np.where(np.isfinite(features.depth_m), features.right_x_px, np.nan).astype(np.float64)


def disparity_depth_m(features: StereoFeatures) -> NDArray[np.float32]:
    """Depth (m) of every keypoint from its stereo disparity, at any depth (the front end's
    ``depth_m`` stops at its limit); NaN where there is no match or the disparity is not
    positive."""
    calib = features.calibration
    disparity = features.keypoints_px[:, 0] - features.right_x_px
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = calib.fx * calib.baseline_m / disparity
    return np.where(disparity > 0, depth, np.nan).astype(np.float32)


def camera_points(
    features: StereoFeatures, rows: NDArray[np.intp], depth_m: NDArray[np.floating]
) -> NDArray[np.float64]:
    """Keypoints ``rows`` at depths ``depth_m`` (m) as (N, 3) points in the left camera's
    optical frame (m)."""
    calib = features.calibration
    z = np.asarray(depth_m, dtype=np.float64)
    uv = features.keypoints_px[rows].astype(np.float64)
    return np.column_stack(
        [(uv[:, 0] - calib.cx) * z / calib.fx, (uv[:, 1] - calib.cy) * z / calib.fy, z]
    )
