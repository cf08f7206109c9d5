"""The built-in ``wheel-odometry`` localizer: odom→base_link from Joy Unit wheel feedback.

Configuration (all optional)::

    [[localizer]]
    plugin = "wheel-odometry"
    name = "wheel-odometry"
    profile = "joyunit-x"            # built-in profile name or path (geometry, plausibility)
    calibration = "chair-cal.toml"   # a calibration file (robotstack odometry calibrate)
    left_radius_multiplier = 1.0     # single multipliers: override the file and the profile
    right_radius_multiplier = 1.0
    track_multiplier = 1.0

The ``wheel_odometry`` input is one :class:`~robotstack.drivers.joyunit.feedback.WheelFeedback`
or a sequence of them (everything since the last update, oldest first).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Generic, Protocol, TypeVar

from robotstack import hookimpl
from robotstack.drivers.joyunit.calibration import Calibration, load_calibration
from robotstack.drivers.joyunit.feedback import WheelFeedback
from robotstack.drivers.joyunit.odometry import WheelOdometry
from robotstack.drivers.joyunit.profile import DEFAULT_PROFILE, load_profile
from robotstack.errors import ConfigError
from robotstack.estimate import ODOM_FRAME, PoseEstimate, Status
from robotstack.geometry import Pose2D
from robotstack.localizer_contract import (
    WHEEL_ODOMETRY,
    Localizer,
    LocalizerContext,
    LocalizerKind,
    LocalizerSpec,
    RegisterLocalizer,
    input_samples,
)
from robotstack.ranges import Range, check_value

PLUGIN_NAME = "wheel-odometry"
_OPTIONS = frozenset(
    {
        "profile",
        "calibration",
        "left_radius_multiplier",
        "right_radius_multiplier",
        "track_multiplier",
    }
)


class _Integrator(Protocol):
    def reset(self, initial_pose: Pose2D | None = None) -> None: ...


_OdometryT = TypeVar("_OdometryT", bound=_Integrator)


class OdometryLocalizer(Generic[_OdometryT]):
    """An integrator of interoceptive samples as a localizer in frame ``odom``: INITIALIZING
    until the integrator has its first estimate; subclasses feed it in :meth:`_integrate`."""

    def __init__(self, name: str, odometry: _OdometryT) -> None:
        self._name = name
        self._odometry = odometry

    @property
    def name(self) -> str:
        return self._name

    @property
    def frame(self) -> str:
        return ODOM_FRAME

    @property
    def odometry(self) -> _OdometryT:
        """The integrator (its counters, distance, bias estimate)."""
        return self._odometry

    def update(self, stamp_ns: int, inputs: Mapping[str, object]) -> PoseEstimate:
        """Integrate the new samples; the estimate is that of the newest one integrated."""
        estimate = self._integrate(inputs)
        if estimate is None:
            return PoseEstimate(
                stamp_ns, self._name, ODOM_FRAME, Status.INITIALIZING, error="no wheel feedback yet"
            )
        return estimate

    def _integrate(self, inputs: Mapping[str, object]) -> PoseEstimate | None:
        raise NotImplementedError

    def reset(self, initial_pose: Pose2D | None = None) -> None:
        self._odometry.reset(initial_pose)


class WheelOdometryLocalizer(OdometryLocalizer[WheelOdometry]):
    """Integrates wheel feedback into poses in frame ``odom`` (see the module docstring)."""

    def _integrate(self, inputs: Mapping[str, object]) -> PoseEstimate | None:
        samples = input_samples(inputs.get(WHEEL_ODOMETRY), WheelFeedback, WHEEL_ODOMETRY)
        for sample in samples:
            self._odometry.update(sample)
        estimate = self._odometry.estimate
        if estimate is None:
            return None
        return PoseEstimate(
            estimate.stamp_ns, self._name, ODOM_FRAME, estimate.status, pose=estimate.pose
        )


def _multiplier(spec: LocalizerSpec, key: str) -> float | None:
    value = spec.options.get(key)
    if value is None:
        return None
    check_value(value, Range(0.5, 1.5), key, source=spec.source)
    return float(value)


def build_wheel_odometry(
    spec: LocalizerSpec, *, other_options: frozenset[str] = frozenset()
) -> WheelOdometry:
    """The integrator configured by ``spec``'s wheel options (see the module docstring);
    ``other_options`` are the keys a localizer built on it adds."""
    known = _OPTIONS | other_options
    unknown = sorted(set(spec.options) - known)
    if unknown:
        raise ConfigError(
            f"unknown option (known: {', '.join(sorted(known))})",
            source=spec.source,
            field=unknown[0],
        )
    profile_option = spec.options.get("profile", DEFAULT_PROFILE)
    if not isinstance(profile_option, str):
        raise ConfigError("must be a profile name or path", source=spec.source, field="profile")
    if "/" in profile_option or profile_option.endswith(".toml"):
        profile = load_profile(spec.path_option("profile"))
    else:
        profile = load_profile(profile_option)
    calibration = Calibration()
    if spec.options.get("calibration") is not None:
        calibration = load_calibration(spec.path_option("calibration"))
    flags = Calibration(
        _multiplier(spec, "left_radius_multiplier"),
        _multiplier(spec, "right_radius_multiplier"),
        _multiplier(spec, "track_multiplier"),
    )
    profile = calibration.overridden(flags).apply(profile)
    return WheelOdometry.from_profile(profile, source=spec.name)


def create_wheel_odometry(spec: LocalizerSpec, context: LocalizerContext) -> Localizer:
    """Factory of the ``wheel-odometry`` plugin."""
    return WheelOdometryLocalizer(spec.name, build_wheel_odometry(spec))


@hookimpl
def robotstack_register_localizers(register: RegisterLocalizer) -> None:
    """Register the built-in ``wheel-odometry`` localizer."""
    register(
        PLUGIN_NAME,
        create_wheel_odometry,
        kind=LocalizerKind.INTEROCEPTIVE,
        inputs=(WHEEL_ODOMETRY,),
        description="wheel odometry from Joy Unit encoder or wheel-speed feedback (frame odom)",
    )
