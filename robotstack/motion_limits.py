"""The motion limits of a drive, shared by its CAN profile (the ``[limits]`` table) and the
velocity smoother that keeps every command inside them."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from robotstack.errors import ConfigError
from robotstack.ranges import POSITIVE, check_fields

#: Each normal acceleration or jerk limit with the stop-profile limit that must be as hard.
STOP_PAIRS = (
    ("max_linear_accel_m_s2", "stop_linear_accel_m_s2"),
    ("max_angular_accel_rad_s2", "stop_angular_accel_rad_s2"),
    ("max_linear_jerk_m_s3", "stop_linear_jerk_m_s3"),
    ("max_angular_jerk_rad_s3", "stop_angular_jerk_rad_s3"),
)


@dataclass(frozen=True)
class MotionLimits:
    """Motion limits (SI units) of the body command and the safety times of a drive.

    - ``max_wheel_speed_m_s``: surface speed of either wheel; with the track it couples v and
      omega (``|v| + |omega| * track / 2``); ``max_forward_m_s`` and ``max_reverse_m_s`` (both
      > 0) bound v, ``max_yaw_rate_rad_s`` bounds omega.
    - ``max_*_accel_*``, ``max_*_jerk_*``: the normal ramps; ``stop_*`` the harder ramps of a
      fault stop (never softer than the normal ones).
    - ``command_timeout_s``: no fresh setpoint for this long -> decelerate to zero;
      ``feedback_watchdog_s``: no drive feedback for this long -> stop and latch.

    Every value must be a finite number > 0; a violation is a :class:`ConfigError` naming the
    field (the loaders re-home it onto their file and key).
    """

    max_wheel_speed_m_s: float
    max_forward_m_s: float
    max_reverse_m_s: float
    max_yaw_rate_rad_s: float
    max_linear_accel_m_s2: float
    max_angular_accel_rad_s2: float
    max_linear_jerk_m_s3: float
    max_angular_jerk_rad_s3: float
    stop_linear_accel_m_s2: float
    stop_angular_accel_rad_s2: float
    stop_linear_jerk_m_s3: float
    stop_angular_jerk_rad_s3: float
    command_timeout_s: float
    feedback_watchdog_s: float

    def __post_init__(self) -> None:
        check_fields(self, dict.fromkeys(FIELDS, POSITIVE))
        for key in ("max_forward_m_s", "max_reverse_m_s"):
            if getattr(self, key) > self.max_wheel_speed_m_s:
                raise ConfigError(
                    f"must not exceed max_wheel_speed_m_s ({self.max_wheel_speed_m_s:g}), "
                    f"got {getattr(self, key)!r}",
                    field=key,
                )
        for normal, hard in STOP_PAIRS:
            if getattr(self, hard) < getattr(self, normal):
                raise ConfigError(
                    f"the stop profile must not be softer than {normal} "
                    f"({getattr(self, normal):g}), got {getattr(self, hard)!r}",
                    field=hard,
                )


#: The field names, in order (the keys of a profile's ``[limits]`` table).
FIELDS = tuple(f.name for f in dataclasses.fields(MotionLimits))
