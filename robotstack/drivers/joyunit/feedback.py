"""Public, decoded values of Joy Unit frames: what the ``wheel_odometry`` input carries and what
the driver, the simulator and recorded-data readers exchange. Plain data, no CAN types."""

from __future__ import annotations

import math
from dataclasses import dataclass

from robotstack.errors import InputError


@dataclass(frozen=True, slots=True)
class WheelFeedback:
    """One wheel feedback frame, decoded and signed so that positive means forward.

    - ``stamp_ns``: stack-clock stamp (ns) of the frame (mapped from the frame's own stamp).
    - ``original_stamp_ns``: the frame's stamp in its own clock domain (kernel wall clock, log
      file), kept for diagnosis; None when the frame carried none.
    - ``counts``: (left, right) raw cumulative encoder counters for an ``encoder_counts`` profile;
      they wrap modulo ``count_modulus``.
    - ``speeds_rad_s``: (left, right) wheel rotation speeds (rad/s) for a ``wheel_speed`` profile.

    Exactly one of ``counts`` and ``speeds_rad_s`` is set.
    """

    stamp_ns: int
    original_stamp_ns: int | None = None
    counts: tuple[int, int] | None = None
    count_modulus: int | None = None
    speeds_rad_s: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if (self.counts is None) == (self.speeds_rad_s is None):
            raise InputError("wheel feedback needs exactly one of counts and speeds_rad_s")
        if self.counts is not None:
            if self.count_modulus is None or self.count_modulus < 2:
                raise InputError("wheel feedback with counts needs a count_modulus >= 2")
            if not all(0 <= c < self.count_modulus for c in self.counts):
                raise InputError(f"counts {self.counts} outside [0, {self.count_modulus})")
        if self.speeds_rad_s is not None and not all(math.isfinite(s) for s in self.speeds_rad_s):
            raise InputError(f"wheel speeds are not finite: {self.speeds_rad_s}")


@dataclass(frozen=True, slots=True)
class DriveStatus:
    """The unit's status frame: raw ``state`` value and what it means, fault bits, e-stop."""

    stamp_ns: int
    state: int
    fault_code: int
    estop: bool
    host_control: bool
    faulted: bool
    battery_voltage_v: float | None = None

    @property
    def fault_reason(self) -> str | None:
        """Why this status forbids motion, or None when it does not."""
        reasons = []
        if self.estop:
            reasons.append("emergency stop")
        if self.faulted:
            reasons.append(f"unit in fault state {self.state}")
        if self.fault_code:
            reasons.append(f"fault bits 0x{self.fault_code:04x}")
        return ", ".join(reasons) or None


@dataclass(frozen=True, slots=True)
class BatteryReading:
    """Battery voltage (V) at ``stamp_ns``."""

    stamp_ns: int
    voltage_v: float


@dataclass(frozen=True, slots=True)
class WheelCommand:
    """A decoded command frame as the unit sees it: wheel surface speeds (m/s, positive
    forward), host-control enable, alive counter (None without one)."""

    left_m_s: float
    right_m_s: float
    enable: bool
    counter: int | None
