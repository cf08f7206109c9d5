"""The records a run hands its :class:`~robotstack.runtime.recorder.Recorder`: one frozen
dataclass per kind of data, each with the stack-clock time the stack received or produced it.

``log_ns`` (stack clock, ns) is *when the stack had the data*: the control cycle that produced
a command, the localization step that consumed an estimate, the moment a CAN frame reached a
frame listener. The data's own stamp (the camera frame's, the feedback's, the kernel's) stays
inside the record (``estimate.stamp_ns``, ``frame.stamp_ns``, :attr:`CanFrameRecord.stamp_ns`)
and is written inside the recorded message. A recorder writes records with non-decreasing log
times in the order it is given them.

``channel`` (a class attribute) names the kind for the recording queue's per-channel bounds
and drop counters.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import can
import numpy as np
from numpy.typing import NDArray

from robotstack.estimate import PoseEstimate
from robotstack.geometry import Pose2D
from robotstack.imu import ImuSample
from robotstack.stereo import StereoFrame


@dataclass(frozen=True, slots=True)
class EstimateRecord:
    """A localizer's estimate (any status), taken in by the stack at ``log_ns``."""

    channel: ClassVar[str] = "estimate"
    log_ns: int
    estimate: PoseEstimate


@dataclass(frozen=True, slots=True)
class TransformsRecord:
    """The REP-105 chain at ``log_ns``: ``map_frame``→odom (``None``: no map selected yet; set
    by the selector step stamped ``map_to_odom_stamp_ns``) and odom→base_link (the odometry
    pose stamped ``stamp_ns``)."""

    channel: ClassVar[str] = "transforms"
    log_ns: int
    stamp_ns: int
    map_frame: str
    map_to_odom: Pose2D | None
    odom_to_base: Pose2D
    map_to_odom_stamp_ns: int | None = None


@dataclass(frozen=True, slots=True)
class SelectionRecord:
    """One selector step on the frame stamped ``stamp_ns``; ``fields``: status, selected, valid
    set, v per map and the stamps (``robotstack.runtime.run_status.selection_record``)."""

    channel: ClassVar[str] = "selection"
    log_ns: int
    stamp_ns: int
    fields: Mapping[str, Any]


@dataclass(frozen=True, slots=True)
class ImageRecord:
    """A camera frame localized at ``log_ns`` (the recorder decimates and encodes)."""

    channel: ClassVar[str] = "image"
    log_ns: int
    frame: StereoFrame


@dataclass(frozen=True, slots=True)
class CommandRecord:
    """The follower's command and the smoothed one sent to the drive, (v m/s, omega rad/s)."""

    channel: ClassVar[str] = "command"
    log_ns: int
    commanded: tuple[float, float]
    smoothed: tuple[float, float]


@dataclass(frozen=True, slots=True)
class CanFrameRecord:
    """A raw CAN frame (``message.is_rx``: received, else sent) seen by a frame listener at
    ``log_ns``; ``stamp_ns`` is its stamp mapped onto the stack clock, ``original_stamp_ns``
    its stamp in the interface's own clock domain (SocketCAN: the kernel's wall clock;
    ``None`` when it has none, e.g. a sent frame)."""

    channel: ClassVar[str] = "can_frame"
    log_ns: int
    message: can.Message
    stamp_ns: int
    original_stamp_ns: int | None


@dataclass(frozen=True, slots=True)
class ImuRecord:
    """IMU samples taken in at ``log_ns`` (one batch), each a row keyed by the ZED2 report
    columns (:data:`robotstack.drivers.zed2.imu_csv.COLUMNS`: ``stamp_ns`` stack clock,
    ``device_time_ns`` the IMU's clock, SI values; keys a sample does not carry are absent)."""

    channel: ClassVar[str] = "imu"
    log_ns: int
    rows: tuple[Mapping[str, int | float | None], ...]


def imu_rows(samples: Sequence[ImuSample]) -> tuple[dict[str, int | float | None], ...]:
    """The rows of core samples (stamps, gyro, accelerometer, IMU temperature)."""
    return tuple(
        {
            "stamp_ns": s.stamp_ns,
            "device_time_ns": s.original_stamp_ns,
            "gyro_x_rad_s": s.angular_velocity_rad_s[0],
            "gyro_y_rad_s": s.angular_velocity_rad_s[1],
            "gyro_z_rad_s": s.angular_velocity_rad_s[2],
            "accel_x_m_s2": s.linear_acceleration_m_s2[0],
            "accel_y_m_s2": s.linear_acceleration_m_s2[1],
            "accel_z_m_s2": s.linear_acceleration_m_s2[2],
            "imu_temp_c": s.temperature_c,
        }
        for s in samples
    )


@dataclass(frozen=True, slots=True)
class DiagnosticRecord:
    """A state change, warning (``fault`` False) or fault."""

    channel: ClassVar[str] = "diagnostic"
    log_ns: int
    text: str
    fault: bool


@dataclass(frozen=True, slots=True)
class MapScene:
    """What one map draws: ``keyframes`` (K, 4, 4) camera poses (map ← camera optical, m) and
    ``points`` (P, 3) map points (map frame, m), decimated."""

    keyframes: NDArray[np.float64]
    points: NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class SceneRecord:
    """What stays put during a run, sent once at its start and latched for late live viewers:
    the camera mount ``T_base_cam`` (4x4, base_link ← camera optical frame), the follower's
    ``reference_line`` ((N, 2) m, ``map_frame``) and each map's keyframes and points."""

    channel: ClassVar[str] = "scene"
    log_ns: int
    map_frame: str
    T_base_cam: NDArray[np.float64] | None
    reference_line: NDArray[np.float64]
    maps: Mapping[str, MapScene] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class RunInfoRecord:
    """A description of the run for the file (MCAP metadata and attachments; a live view and
    other recorders ignore it): ``metadata`` name → string pairs, ``attachments`` file name →
    (media type, bytes)."""

    channel: ClassVar[str] = "run_info"
    log_ns: int
    metadata: Mapping[str, Mapping[str, str]]
    attachments: Mapping[str, tuple[str, bytes]] = field(default_factory=dict)


#: Every record a :class:`~robotstack.runtime.recorder.Recorder` takes.
Record = (
    EstimateRecord
    | TransformsRecord
    | SelectionRecord
    | ImageRecord
    | CommandRecord
    | CanFrameRecord
    | ImuRecord
    | DiagnosticRecord
    | SceneRecord
    | RunInfoRecord
)
