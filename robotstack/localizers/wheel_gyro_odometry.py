"""The built-in ``wheel-gyro-odometry`` localizer: wheel translation, gyroscope heading.

Configuration: every ``wheel-odometry`` option (profile, calibration, multipliers), plus::

    [[localizer]]
    plugin = "wheel-gyro-odometry"
    name = "wheel-gyro"
    imu_mount_rpy_deg = [0.0, 0.0, 0.0]   # IMU frame in base_link: roll, pitch, yaw (deg, xyz)
    stale_s = 0.1                         # IMU this far behind the wheels: wheel yaw instead
    still_s = 0.5                         # wheels still this long: hold heading, learn bias
    still_tolerance_m = 0.002             # ... each wheel moving less than this meanwhile
    bias_time_constant_s = 10.0           # bias averaging / tracking time constant
    initial_bias_rad_s = 0.0              # z bias (base_link) before the first standstill

Without ``imu_mount_rpy_deg`` the runtime's ``imu_mount`` resource (a 3x3 rotation IMU →
base_link, e.g. from the ZED calibration's IMU transform and the camera mount) is used, else
identity. Inputs: ``wheel_odometry`` and ``imu``; see :mod:`robotstack.localizers.gyro_yaw` for
the integration, the standstill bias estimate and the fallback to wheel yaw.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from robotstack import hookimpl
from robotstack.drivers.joyunit.feedback import WheelFeedback
from robotstack.errors import ConfigError
from robotstack.estimate import PoseEstimate
from robotstack.imu import ImuSample
from robotstack.localizer_contract import (
    IMU,
    WHEEL_ODOMETRY,
    Localizer,
    LocalizerContext,
    LocalizerKind,
    LocalizerSpec,
    RegisterLocalizer,
    input_samples,
)
from robotstack.localizers.gyro_yaw import WheelGyroOdometry
from robotstack.localizers.wheel_odometry import OdometryLocalizer, build_wheel_odometry
from robotstack.ranges import FINITE, POSITIVE, check_value

PLUGIN_NAME = "wheel-gyro-odometry"
#: Positive numbers of the options (name -> default).
_NUMBERS: Mapping[str, float] = {
    "stale_s": 0.1,
    "still_s": 0.5,
    "still_tolerance_m": 0.002,
    "bias_time_constant_s": 10.0,
}
_OPTIONS = frozenset({*_NUMBERS, "imu_mount_rpy_deg", "initial_bias_rad_s"})


class WheelGyroOdometryLocalizer(OdometryLocalizer[WheelGyroOdometry]):
    """Feeds :class:`WheelGyroOdometry` from the ``wheel_odometry`` and ``imu`` inputs."""

    def _integrate(self, inputs: Mapping[str, object]) -> PoseEstimate | None:
        return self._odometry.update(
            input_samples(inputs.get(WHEEL_ODOMETRY), WheelFeedback, WHEEL_ODOMETRY),
            input_samples(inputs.get(IMU), ImuSample, IMU),
        )


def _number(spec: LocalizerSpec, key: str, default: float, *, positive: bool) -> float:
    value: Any = spec.options.get(key, default)
    check_value(value, POSITIVE if positive else FINITE, key, source=spec.source)
    return float(value)


def _mount(spec: LocalizerSpec, context: LocalizerContext) -> np.ndarray:
    rpy = spec.options.get("imu_mount_rpy_deg")
    if rpy is None:
        resource = context.resources.get("imu_mount")
        return np.eye(3) if resource is None else np.asarray(resource, dtype=float)
    if not isinstance(rpy, list) or len(rpy) != 3 or any(map(FINITE.problem, rpy)):
        raise ConfigError(
            f"must be [roll, pitch, yaw] in degrees, got {rpy!r}",
            source=spec.source,
            field="imu_mount_rpy_deg",
        )
    matrix: np.ndarray = Rotation.from_euler(
        "xyz", [float(v) for v in rpy], degrees=True
    ).as_matrix()
    return matrix


def create_wheel_gyro_odometry(spec: LocalizerSpec, context: LocalizerContext) -> Localizer:
    """Factory of the ``wheel-gyro-odometry`` plugin."""
    wheel = build_wheel_odometry(spec, other_options=_OPTIONS)
    numbers = {k: _number(spec, k, d, positive=True) for k, d in _NUMBERS.items()}
    odometry = WheelGyroOdometry(
        wheel,
        _mount(spec, context),
        initial_bias_rad_s=_number(spec, "initial_bias_rad_s", 0.0, positive=False),
        source=spec.name,
        **numbers,
    )
    return WheelGyroOdometryLocalizer(spec.name, odometry)


@hookimpl
def robotstack_register_localizers(register: RegisterLocalizer) -> None:
    """Register the built-in ``wheel-gyro-odometry`` localizer."""
    register(
        PLUGIN_NAME,
        create_wheel_gyro_odometry,
        kind=LocalizerKind.INTEROCEPTIVE,
        inputs=(WHEEL_ODOMETRY, IMU),
        description="wheel odometry with the heading from a gyroscope (frame odom)",
    )
