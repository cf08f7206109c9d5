"""The pose layer: what every localizer, built in or third party, emits."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from robotstack.errors import InputError
from robotstack.geometry import Pose2D

ODOM_FRAME = "odom"


class Status(enum.Enum):
    """State of a localizer's estimate."""

    OK = "ok"
    LOST = "lost"
    INITIALIZING = "initializing"


@dataclass(frozen=True, slots=True)
class PoseEstimate:
    """One pose from one localizer.

    - ``stamp_ns``: stack-clock time (ns) the pose is valid at.
    - ``source``: the localizer instance's name (e.g. ``map1``, ``wheel-odometry``).
    - ``frame``: the parent frame: a map id for map localizers, ``odom`` for odometry; the child
      frame is always ``base_link``.
    - ``pose``: parent→base_link, metres and radians. Required when ``status`` is OK; may be the
      last known pose or ``None`` otherwise.
    - ``covariance``: optional 3x3 covariance of (x, y, yaw) in m² / rad².
    - ``quality``: optional figure of merit (e.g. PnP inlier count), larger is better.
    - ``error``: text of the failure that made this estimate LOST, if any.
    """

    stamp_ns: int
    source: str
    frame: str
    status: Status
    pose: Pose2D | None = None
    covariance: NDArray[np.float64] | None = field(default=None, compare=False)
    quality: float | None = None
    error: str | None = None

    def __post_init__(self) -> None:
        where = f"estimate from {self.source!r}"
        if not self.source:
            raise InputError("estimate has an empty source name")
        if not self.frame:
            raise InputError("estimate has an empty frame", source=where)
        if self.status is Status.OK and self.pose is None:
            raise InputError("status OK needs a pose", source=where)
        if self.covariance is not None:
            cov = np.asarray(self.covariance, dtype=np.float64)
            if cov.shape != (3, 3) or not np.all(np.isfinite(cov)):
                raise InputError("covariance must be a finite 3x3 matrix", source=where)
            object.__setattr__(self, "covariance", cov)
        if self.quality is not None and not math.isfinite(self.quality):
            raise InputError(f"quality is not finite: {self.quality!r}", source=where)

    @property
    def ok(self) -> bool:
        """True when the estimate carries a usable pose."""
        return self.status is Status.OK

    @staticmethod
    def lost(stamp_ns: int, source: str, frame: str, error: str | None = None) -> PoseEstimate:
        """A LOST estimate with an optional error text."""
        return PoseEstimate(stamp_ns, source, frame, Status.LOST, error=error)
