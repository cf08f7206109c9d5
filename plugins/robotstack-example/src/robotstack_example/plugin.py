"""A localizer that reports a fixed, surveyed pose (e.g. a docking station) for every frame."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from robotstack import hookimpl
from robotstack.errors import ConfigError
from robotstack.estimate import PoseEstimate, Status
from robotstack.geometry import Pose2D
from robotstack.localizer_contract import (
    STEREO_FRAME,
    LocalizerContext,
    LocalizerKind,
    LocalizerSpec,
    RegisterLocalizer,
)
from robotstack.ranges import FINITE, check_value


class FixedPoseLocalizer:
    """map→base_link is always ``pose`` (m, m, rad) in frame ``frame``, with a diagonal
    covariance of ``sigma_m`` (x, y) and ``sigma_rad`` (yaw)."""

    def __init__(
        self, *, name: str, frame: str, pose: Pose2D, sigma_m: float, sigma_rad: float
    ) -> None:
        self._name = name
        self._frame = frame
        self._pose = pose
        self._covariance = np.diag([sigma_m**2, sigma_m**2, sigma_rad**2])
        self._started = False

    @property
    def name(self) -> str:
        return self._name

    @property
    def frame(self) -> str:
        return self._frame

    def update(self, stamp_ns: int, inputs: Mapping[str, object]) -> PoseEstimate:
        if STEREO_FRAME not in inputs:
            return PoseEstimate.lost(stamp_ns, self._name, self._frame, "no camera frame")
        if not self._started:  # the first frame only starts it, to show INITIALIZING
            self._started = True
            return PoseEstimate(stamp_ns, self._name, self._frame, Status.INITIALIZING)
        return PoseEstimate(
            stamp_ns=stamp_ns,
            source=self._name,
            frame=self._frame,
            status=Status.OK,
            pose=self._pose,
            covariance=self._covariance,
        )

    def reset(self, initial_pose: Pose2D | None = None) -> None:
        self._started = False


def _number(spec: LocalizerSpec, key: str, default: float) -> float:
    value: Any = spec.options.get(key, default)
    check_value(value, FINITE, key, source=spec.source)
    return float(value)


def create(spec: LocalizerSpec, context: LocalizerContext) -> FixedPoseLocalizer:
    """Factory: one instance per ``[[localizer]]`` entry with ``plugin = "fixed-pose"``."""
    frame = spec.options.get("frame", "map")
    if not isinstance(frame, str) or not frame:
        raise ConfigError("must be a non-empty frame name", source=spec.source, field="frame")
    pose = Pose2D(_number(spec, "x", 0.0), _number(spec, "y", 0.0), _number(spec, "yaw", 0.0))
    return FixedPoseLocalizer(
        name=spec.name,
        frame=frame,
        pose=pose,
        sigma_m=_number(spec, "sigma_m", 0.05),
        sigma_rad=_number(spec, "sigma_rad", 0.02),
    )


@hookimpl
def robotstack_register_localizers(register: RegisterLocalizer) -> None:
    register(
        "fixed-pose",
        create,
        kind=LocalizerKind.MAP,
        inputs=(STEREO_FRAME,),
        description="a fixed, surveyed pose for every camera frame (an example)",
    )
