"""The localizer contract: what a localizer is, what it consumes, how it is built.

A plugin registers a :class:`LocalizerPlugin` (a factory plus its declared kind and inputs). The
configuration then creates any number of instances of it, e.g. one visual localizer per map::

    [[localizer]]
    plugin = "visual-sparse-map"
    name = "map1"
    map = "maps/cond1.map"

Inputs are named streams. The runtime hands each localizer, at each update, only the inputs it
declared. Built-in input names are the constants below; a plugin can declare an input type of its
own (derived from other inputs, computed once per frame for every localizer that uses it) through
the ``robotstack_register_inputs`` hook.
"""

from __future__ import annotations

import enum
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, TypeVar, runtime_checkable

from robotstack.clock import Clock
from robotstack.estimate import PoseEstimate
from robotstack.geometry import Pose2D

#: Raw rectified stereo pair: a :class:`robotstack.stereo.StereoFrame`.
STEREO_FRAME = "stereo_frame"
#: Wheel encoder feedback from the drive, as published by the Joy Unit driver.
WHEEL_ODOMETRY = "wheel_odometry"
#: IMU samples: a sequence of :class:`robotstack.imu.ImuSample`, oldest first.
IMU = "imu"

_T = TypeVar("_T")

NAME_PATTERN = re.compile(r"^[a-z0-9][a-z0-9_.-]{0,63}$")


def input_samples(value: object, kind: type[_T], name: str) -> list[_T]:
    """Input ``name`` as a list: None is no samples, one ``kind`` is one, a sequence of them is
    itself (oldest first); anything else is an :class:`~robotstack.errors.InputError`."""
    from robotstack.errors import InputError

    if value is None:
        return []
    if isinstance(value, kind):
        return [value]
    if isinstance(value, Sequence) and all(isinstance(v, kind) for v in value):
        return list(value)
    raise InputError(
        f"expected {kind.__name__} or a sequence of them, got {type(value).__name__}", field=name
    )


class LocalizerKind(enum.Enum):
    """``MAP``: estimates map→base_link in a pre-built map. ``INTEROCEPTIVE``: estimates
    odom→base_link from the robot's own motion (wheel odometry, IMU)."""

    MAP = "map"
    INTEROCEPTIVE = "interoceptive"


@runtime_checkable
class Localizer(Protocol):
    """One running localizer instance.

    ``update`` is called with the stack-clock stamp of the newest input and a mapping holding
    exactly the declared inputs that have new data; it returns the estimate for that stamp (LOST
    when it cannot localize: a localizer must prefer LOST over a confident wrong pose). It must
    not block on I/O or read the wall clock. ``reset`` drops all tracking state (but not the map).
    """

    @property
    def name(self) -> str:
        """Instance name, unique in a run (``map1``, ``wheel-odometry``)."""
        ...

    @property
    def frame(self) -> str:
        """Parent frame of the estimates: the map id, or ``odom``."""
        ...

    def update(self, stamp_ns: int, inputs: Mapping[str, object]) -> PoseEstimate:
        """Consume the inputs valid at ``stamp_ns`` (ns, stack clock) and return an estimate."""
        ...

    def reset(self, initial_pose: Pose2D | None = None) -> None:
        """Forget tracking state; optionally start from ``initial_pose`` in :attr:`frame`."""
        ...


@dataclass(frozen=True)
class LocalizerSpec:
    """One ``[[localizer]]`` entry of a configuration.

    ``options`` holds every key other than ``plugin`` and ``name``; ``base_dir`` is the folder of
    the configuration file, against which relative paths in ``options`` are resolved.
    """

    name: str
    plugin: str
    options: Mapping[str, Any] = field(default_factory=dict)
    base_dir: Path = field(default_factory=Path)
    source: str = "<config>"

    def path_option(self, key: str) -> Path:
        """An option that names a file, resolved against :attr:`base_dir`."""
        from robotstack.errors import ConfigError

        value = self.options.get(key)
        if not isinstance(value, str) or not value:
            raise ConfigError(
                f"localizer {self.name!r} needs {key!r} as a path string",
                source=self.source,
                field=key,
            )
        path = Path(value)
        return path if path.is_absolute() else self.base_dir / path


@dataclass(frozen=True)
class LocalizerContext:
    """What the runtime lends to localizer factories: the clock and shared resources by name
    (for example ``"camera_mount"``, the base_link→camera extrinsic)."""

    clock: Clock
    resources: Mapping[str, object] = field(default_factory=dict)


LocalizerFactory = Callable[[LocalizerSpec, LocalizerContext], Localizer]


@dataclass(frozen=True)
class LocalizerPlugin:
    """A registered localizer type."""

    name: str
    factory: LocalizerFactory
    kind: LocalizerKind
    inputs: tuple[str, ...]
    description: str
    distribution: str | None = None


InputDeriver = Callable[[Mapping[str, object]], object]
InputDeriverFactory = Callable[[LocalizerContext], InputDeriver]


@dataclass(frozen=True)
class InputType:
    """A named input stream. ``requires`` lists the inputs it is derived from; ``factory`` builds,
    once per run, the function that derives it from those inputs (once per new frame, shared by
    every localizer that consumes it). Raw inputs have ``factory=None``."""

    name: str
    description: str
    requires: tuple[str, ...] = ()
    factory: InputDeriverFactory | None = None
    distribution: str | None = None


BUILTIN_INPUTS: tuple[InputType, ...] = (
    InputType(STEREO_FRAME, "rectified stereo pair (StereoFrame)"),
    InputType(WHEEL_ODOMETRY, "wheel encoder feedback from the drive (WheelFeedback)"),
    InputType(IMU, "inertial samples, gyroscope and accelerometer (ImuSample sequence)"),
)


class RegisterLocalizer(Protocol):
    """The registrar passed to ``robotstack_register_localizers``."""

    def __call__(
        self,
        name: str,
        factory: LocalizerFactory,
        *,
        kind: LocalizerKind,
        inputs: tuple[str, ...],
        description: str,
    ) -> None: ...


class RegisterInput(Protocol):
    """The registrar passed to ``robotstack_register_inputs``."""

    def __call__(
        self,
        name: str,
        *,
        description: str,
        requires: tuple[str, ...],
        factory: InputDeriverFactory,
    ) -> None: ...
