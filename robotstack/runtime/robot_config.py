"""One TOML file that describes a robot: drive and CAN bus, camera and mount, visual front end,
localizers, map selector, reference route, waypoint follower, control loop, limits and the Zenoh
configuration file.

Layers, later wins: built-in defaults < the file < ``ROBOTSTACK_*`` environment variables
(``ROBOTSTACK_CAN__CHANNEL=vcan0``) < CLI flags (``--set can.channel=vcan0``, see
:func:`flag_overrides`). Every table rejects unknown keys, and every error names the file (or the
variable or ``--set`` flag that set the key) and the dotted key
(``robot.toml: follower.lookahead_m: must be > 0, got -1``). Relative paths (route
file, map files, the profile when it is a path, the camera source's file target) are resolved
against the folder of the file. The full key reference is in ``docs/navigation.md``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from robotstack.config import ConfigView, env_overrides, load_layered, merge
from robotstack.control.follower import FollowerParams
from robotstack.drivers.joyunit.profile import Profile
from robotstack.errors import ConfigError, InputError
from robotstack.localizer_contract import NAME_PATTERN, LocalizerSpec
from robotstack.localizers.visual.frontend import FrontEndConfig
from robotstack.localizers.visual.model import R_BASE_OPTICAL
from robotstack.motion_limits import FIELDS as LIMIT_FIELDS
from robotstack.motion_limits import MotionLimits
from robotstack.selection.params import SelectorParams
from robotstack.sources import SOURCES, SourceSpec, SourceTarget, parse_source_spec

#: Schemes that replay recorded files, whose targets are paths (the registry's facts).
FILE_SOURCE_SCHEMES = frozenset(
    scheme for scheme, kind in SOURCES.items() if kind.replay and kind.target is SourceTarget.PATH
)
CAN_INTERFACES = frozenset({"socketcan", "virtual"})
#: The interoceptive localizers whose drive profile must be ``can.profile``.
ODOMETRY_PLUGINS = frozenset({"wheel-odometry", "wheel-gyro-odometry"})
#: The localizer whose ``zenoh_config`` defaults to ``zenoh.config``.
ZENOH_REMOTE_PLUGIN = "zenoh-remote"
#: Limits a robot file may tighten (never loosen) relative to the drive profile.
TIGHTENABLE_LIMITS = frozenset(
    {
        "max_wheel_speed_m_s",
        "max_forward_m_s",
        "max_reverse_m_s",
        "max_yaw_rate_rad_s",
        "max_linear_accel_m_s2",
        "max_angular_accel_rad_s2",
        "max_linear_jerk_m_s3",
        "max_angular_jerk_rad_s3",
        "command_timeout_s",
        "feedback_watchdog_s",
    }
)
#: Old spellings of ``[follower]`` keys (units ``_mps``/``_radps`` before the ``_m_s``/``_rad_s``
#: convention), still read with a warning.
DEPRECATED_FOLLOWER_KEYS = {
    "max_speed_mps": "max_speed_m_s",
    "max_yaw_rate_radps": "max_yaw_rate_rad_s",
    "min_speed_mps": "min_speed_m_s",
}
_TOP_KEYS = frozenset(
    {
        "robot",
        "can",
        "camera",
        "frontend",
        "localizer",
        "selector",
        "route",
        "follower",
        "control",
        "limits",
        "zenoh",
        "imu",
    }
)
#: ``[imu] device`` values besides a hidraw path.
IMU_DEVICES = ("off", "auto", "sim")
#: The interoceptive localizers that read the ``imu`` input.
IMU_PLUGINS = frozenset({"wheel-gyro-odometry"})

DEFAULTS: Mapping[str, Any] = {
    "robot": {"name": "robot"},
    "can": {"profile": "joyunit-x", "interface": "socketcan", "channel": "can0"},
    "control": {"rate_hz": 50.0, "max_pose_age_s": 0.3, "status_rate_hz": 4.0},
}


@dataclass(frozen=True)
class CanConfig:
    """``[can]``: the drive's protocol profile and the bus it is on.

    - ``profile``: a built-in profile name (``joyunit-x``) or a resolved path to a profile TOML.
    - ``interface``: python-can interface, ``socketcan`` (real bus) or ``virtual`` (in-process).
    - ``channel``: ``can0``, ``vcan0``, or a virtual channel name.
    - ``bitrate``: bit/s when the interface sets it (SocketCAN takes it from ``ip link``), or None.
    - ``simulator``: run the Joy Unit simulator peer on the bus (``virtual`` interface only).

    Odometry calibration multipliers are options of the ``wheel-odometry`` ``[[localizer]]``.
    """

    profile: str
    interface: str
    channel: str
    bitrate: int | None = None
    simulator: bool = False


@dataclass(frozen=True)
class CameraMount:
    """``[camera.mount]``: pose of the left camera's body frame (REP-103 axes: x forward along
    the lens axis, y left, z up) in base_link; metres and radians, roll-pitch-yaw about fixed
    x, y, z. For a ZED2 the left lens sits ``baseline/2`` (60 mm) left of the housing centre."""

    x_m: float = 0.0
    y_m: float = 0.0
    z_m: float = 0.0
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0

    def T_base_cam(self) -> NDArray[np.float64]:
        """4x4 base_link ← camera optical frame (z forward, x right, y down) transform."""
        body = Rotation.from_euler("xyz", [self.roll_rad, self.pitch_rad, self.yaw_rad])
        transform = np.eye(4)
        transform[:3, :3] = body.as_matrix() @ R_BASE_OPTICAL
        transform[:3, 3] = (self.x_m, self.y_m, self.z_m)
        return transform


@dataclass(frozen=True)
class CameraConfig:
    """``[camera]``: the stereo source spec (see :mod:`robotstack.sources`) and the
    mount, ``None`` when ``[camera.mount]`` is absent (then each map's stored mount is used)."""

    source: str
    mount: CameraMount | None

    @property
    def spec(self) -> SourceSpec:
        """The parsed source spec."""
        return parse_source_spec(self.source)


@dataclass(frozen=True)
class ImuConfig:
    """``[imu]``: the inertial sensor that feeds the ``imu`` input (``wheel-gyro-odometry``).

    - ``device``: ``off`` (default: no IMU), ``auto`` (the first ZED sensor interface found over
      HID, looked for again while it is missing), a hidraw node (``/dev/hidraw3``), or ``sim``
      (the simulated IMU on the simulated chair; ``can.simulator`` only).
    - ``roll_rad``/``pitch_rad``/``yaw_rad``: the IMU's axes in the left camera's body frame
      (REP-103, as ``[camera.mount]``), roll-pitch-yaw about fixed x, y, z (rad). The ZED2's
      factory calibration file has no IMU section that could be confirmed, so this comes from
      the robot description; with ``[camera.mount]`` the IMU's rotation into base_link is the
      mount's rotation times this one, without it this one alone.
    - ``stale_s``: no sample for this long (s) shows the IMU as stale in the run status.
    """

    device: str = "off"
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    stale_s: float = 0.1

    @property
    def enabled(self) -> bool:
        """Whether an IMU is read at all."""
        return self.device != "off"

    def R_cam_imu(self) -> NDArray[np.float64]:
        """3x3 rotation taking IMU-frame vectors into the left camera's body frame."""
        matrix: NDArray[np.float64] = Rotation.from_euler(
            "xyz", [self.roll_rad, self.pitch_rad, self.yaw_rad]
        ).as_matrix()
        return matrix


@dataclass(frozen=True)
class RouteConfig:
    """``[route]``: where the reference line comes from, exactly one of

    - ``map``: the name of a ``[[localizer]]`` whose ``map`` file's keyframe line is used (the
      maps are aligned into one frame, so any of them serves), or
    - ``file``: a route file (CSV ``x,y[,yaw]`` or TUM, see
      :mod:`robotstack.control.reference_line`), resolved path;

    and ``start_index``, the keyframe the run starts from (0 by default).
    """

    map: str | None
    file: Path | None
    start_index: int = 0


@dataclass(frozen=True)
class ControlConfig:
    """``[control]``: the control loop.

    - ``rate_hz``: loop rate (Hz, 50 by default), independent of the camera rate.
    - ``max_pose_age_s``: a selected pose older than this (s), even propagated with odometry,
      stops the chair.
    - ``status_rate_hz``: refresh rate of the live status line (Hz).
    """

    rate_hz: float = 50.0
    max_pose_age_s: float = 0.3
    status_rate_hz: float = 4.0

    @property
    def period_s(self) -> float:
        """Loop period (s)."""
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class RobotConfig:
    """A loaded robot description. ``source`` is the file (or ``<defaults>``), ``base_dir`` its
    folder. ``frontend`` is the ORB front end of the ``visual-sparse-map`` plugin (the run's
    ``"visual_frontend"`` resource). ``limits`` holds the ``[limits]`` overrides only;
    :meth:`limits_for` applies them to a drive profile's limits. Errors about a key name what
    set it (:meth:`source_of`)."""

    name: str
    source: str
    base_dir: Path
    can: CanConfig
    camera: CameraConfig
    frontend: FrontEndConfig
    localizers: tuple[LocalizerSpec, ...]
    selector: SelectorParams
    route: RouteConfig
    follower: FollowerParams
    control: ControlConfig
    limits: Mapping[str, float] = field(default_factory=dict)
    #: ``[zenoh] config``: the Zenoh configuration file (JSON5) of every session the run opens
    #: (``navigate --zenoh``, ``zenoh-remote`` localizers), resolved; None for the safe defaults.
    zenoh_config: Path | None = None
    #: Dotted keys set by an environment variable or a flag, to its name (see ConfigView).
    origins: Mapping[str, str] = field(default_factory=dict)
    #: What loading noticed without refusing (deprecated key spellings); printed by the commands.
    warnings: tuple[str, ...] = ()
    imu: ImuConfig = field(default_factory=ImuConfig)

    def imu_to_base(self) -> NDArray[np.float64]:
        """3x3 rotation taking IMU-frame vectors into base_link: ``[camera.mount]``'s body
        rotation (identity without one) times ``[imu]``'s."""
        mount = self.camera.mount
        body = (
            np.eye(3)
            if mount is None
            else Rotation.from_euler(
                "xyz", [mount.roll_rad, mount.pitch_rad, mount.yaw_rad]
            ).as_matrix()
        )
        rotation: NDArray[np.float64] = body @ self.imu.R_cam_imu()
        return rotation

    def source_of(self, key: str) -> str:
        """What set the dotted ``key``: the variable or ``--set`` flag, else :attr:`source`."""
        return ConfigView({}, source=self.source, origins=self.origins).origin(key)

    def limits_for(self, profile: Profile) -> MotionLimits:
        """The profile's limits tightened by ``[limits]``; the follower must fit inside them.

        Raises :class:`ConfigError` naming the key when an override would loosen a limit or
        leave the limits inconsistent (a wheel speed below the forward speed), or when
        ``follower.max_speed_m_s`` / ``max_yaw_rate_rad_s`` exceed the resulting limits.
        """
        base = profile.limits
        for key, value in self.limits.items():
            allowed = float(getattr(base, key))
            if value > allowed:
                raise ConfigError(
                    f"may only tighten the drive profile {profile.name!r} ({allowed}), got {value}",
                    source=self.source_of(f"limits.{key}"),
                    field=f"limits.{key}",
                )
        view = ConfigView({}, source=self.source, prefix="limits", origins=self.origins)
        limits = view.build(functools.partial(dataclasses.replace, base), **self.limits)
        if self.follower.max_speed_m_s > limits.max_forward_m_s:
            raise ConfigError(
                f"{self.follower.max_speed_m_s} m/s exceeds limits.max_forward_m_s "
                f"({limits.max_forward_m_s})",
                source=self.source_of("follower.max_speed_m_s"),
                field="follower.max_speed_m_s",
            )
        if self.follower.max_yaw_rate_rad_s > limits.max_yaw_rate_rad_s:
            raise ConfigError(
                f"{self.follower.max_yaw_rate_rad_s} rad/s exceeds limits.max_yaw_rate_rad_s "
                f"({limits.max_yaw_rate_rad_s})",
                source=self.source_of("follower.max_yaw_rate_rad_s"),
                field="follower.max_yaw_rate_rad_s",
            )
        return limits


def flag_overrides(assignments: Sequence[str]) -> dict[str, Any]:
    """The CLI layer from ``key.sub=value`` assignments; values are TOML literals where they
    parse (``0.5``, ``true``, ``"x"``), strings otherwise, exactly as environment variables."""
    environ: dict[str, str] = {}
    for text in assignments:
        key, sep, value = text.partition("=")
        key = key.strip()
        if not sep or not key or not all(part for part in key.split(".")):
            raise ConfigError(f"expected KEY=VALUE with a dotted key, got {text!r}", source="--set")
        environ["ROBOTSTACK_" + key.replace(".", "__").upper()] = value
    layer: dict[str, Any] = {}
    for name, value in environ.items():
        layer = merge(layer, env_overrides({name: value}))
    return layer


def load_robot_config(
    path: str | Path | None,
    *,
    environ: Mapping[str, str],
    flags: Mapping[str, Any] | None = None,
    flag_names: Mapping[str, str] | None = None,
) -> RobotConfig:
    """Load a robot description: defaults < ``path`` < ``environ`` (``ROBOTSTACK_*``) < ``flags``.

    ``path`` None uses the defaults alone (then ``camera.source`` and a route must come from the
    environment or flags). ``flag_names`` maps a dotted key to the command's own flag that set it
    (``{"zenoh.config": "--zenoh-config"}``), named in errors; ``--set`` otherwise.
    """
    root = load_layered(
        defaults=DEFAULTS, path=path, environ=environ, flags=flags, flag_names=flag_names
    )
    base_dir = Path(path).resolve().parent if path is not None else Path.cwd()
    return parse_robot_config(root, base_dir=base_dir)


def parse_robot_config(root: ConfigView, *, base_dir: Path) -> RobotConfig:
    """Build a :class:`RobotConfig` from a merged configuration view."""
    root.check_known(_TOP_KEYS)
    robot = root.table("robot")
    robot.check_known({"name"})
    can = _parse_can(root.table("can"), base_dir)
    zenoh_config = _parse_zenoh(root.table("zenoh"), base_dir)
    localizers = _parse_localizers(root, base_dir, can.profile, zenoh_config)
    warnings: list[str] = []
    follower = root.table("follower").renamed(DEPRECATED_FOLLOWER_KEYS, warnings)
    imu = _parse_imu(root.table("imu"), can, localizers)
    return RobotConfig(
        name=robot.get_str("name"),
        source=root.source,
        base_dir=base_dir,
        can=can,
        camera=_parse_camera(root.table("camera", required=True), base_dir),
        frontend=_build(root.table("frontend"), FrontEndConfig),
        localizers=localizers,
        selector=SelectorParams.from_config(root.table("selector")),
        route=_parse_route(root.table("route"), localizers, base_dir),
        follower=_build(follower, FollowerParams),
        control=_parse_control(root.table("control")),
        limits=_parse_limits(root.table("limits")),
        zenoh_config=zenoh_config,
        origins=follower.origins,  # the root's, with the deprecated keys moved
        warnings=tuple(warnings),
        imu=imu,
    )


def _resolve(base_dir: Path, text: str) -> Path:
    path = Path(text).expanduser()
    return path if path.is_absolute() else base_dir / path


def _profile_ref(base_dir: Path, text: str) -> str:
    """A built-in profile name as is; a profile path (with a '/' or a .toml suffix) resolved."""
    if "/" in text or text.endswith(".toml"):
        return str(_resolve(base_dir, text))
    return text


def _parse_can(view: ConfigView, base_dir: Path) -> CanConfig:
    view.check_known({"profile", "interface", "channel", "bitrate", "simulator"})
    profile = view.get_str("profile")
    if not profile:
        raise view.error("profile", "must not be empty")
    profile = _profile_ref(base_dir, profile)
    interface = view.get_str("interface")
    if interface not in CAN_INTERFACES:
        known = ", ".join(sorted(CAN_INTERFACES))
        raise view.error("interface", f"unknown interface {interface!r} (known: {known})")
    channel = view.get_str("channel")
    if not channel:
        raise view.error("channel", "must not be empty")
    bitrate = view.get_int("bitrate", 0, min=0, max=8_000_000) or None
    simulator = view.get_bool("simulator", False)
    if simulator and interface != "virtual":
        raise view.error(
            "simulator",
            "the drive simulator runs only on the 'virtual' interface, never a real bus",
        )
    return CanConfig(
        profile=profile, interface=interface, channel=channel, bitrate=bitrate, simulator=simulator
    )


def _parse_camera(view: ConfigView, base_dir: Path) -> CameraConfig:
    view.check_known({"source", "mount"})
    text = view.get_str("source")
    try:
        spec = parse_source_spec(text)
    except InputError as exc:
        raise view.error("source", str(exc)) from exc
    if spec.kind.target is SourceTarget.PATH and spec.target:
        resolved = _resolve(base_dir, spec.target)
        query = text.partition("?")[2]
        text = f"{spec.scheme}:{resolved}" + (f"?{query}" if query else "")
    if "mount" not in view.data:
        return CameraConfig(source=text, mount=None)
    mount_view = view.table("mount")
    names = [f.name for f in dataclasses.fields(CameraMount)]
    mount_view.check_known(set(names))
    mount = CameraMount(**{n: mount_view.get_float(n, 0.0) for n in names})
    for name in ("roll_rad", "pitch_rad", "yaw_rad"):
        if abs(getattr(mount, name)) > math.pi:
            raise mount_view.error(name, f"must be within [-pi, pi], got {getattr(mount, name)}")
    return CameraConfig(source=text, mount=mount)


def _typed_values(view: ConfigView, cls: type[Any]) -> dict[str, Any]:
    """The keys of ``view`` that are fields of dataclass ``cls``, each read with the type of the
    field's default (so a wrong type is an error naming the key); unknown keys are errors."""
    known = dataclasses.fields(cls)
    view.check_known({f.name for f in known})
    values: dict[str, Any] = {}
    for f in known:
        if f.name not in view.data:
            continue
        default = f.default
        if isinstance(default, bool):
            values[f.name] = view.get_bool(f.name)
        elif isinstance(default, int):
            values[f.name] = view.get_int(f.name)
        elif isinstance(default, float):
            values[f.name] = view.get_float(f.name)
        else:
            values[f.name] = view.get_str(f.name)
    return values


def _build(view: ConfigView, cls: type[Any]) -> Any:
    """``cls(**values)``, its own range errors re-homed on this table's key and what set it (the
    errors of reading the values already name theirs)."""
    return view.build(cls, **_typed_values(view, cls))


def _parse_zenoh(view: ConfigView, base_dir: Path) -> Path | None:
    view.check_known({"config"})
    if "config" not in view.data:
        return None
    text = view.get_str("config")
    if not text:
        raise view.error("config", "must name a Zenoh configuration file (JSON5)")
    return _resolve(base_dir, text)


def _parse_localizers(
    root: ConfigView, base_dir: Path, can_profile: str, zenoh_config: Path | None
) -> tuple[LocalizerSpec, ...]:
    """The ``[[localizer]]`` specs. A ``wheel-odometry`` entry takes ``can.profile`` as its
    ``profile`` unless it names the same one itself: the drive has one geometry. A
    ``zenoh-remote`` entry takes ``zenoh.config`` as its ``zenoh_config`` unless it names its
    own."""
    views = root.tables("localizer")
    if not views:
        raise root.error("localizer", "at least one [[localizer]] entry is needed")
    specs: list[LocalizerSpec] = []
    seen: set[str] = set()
    for view in views:
        name = view.get_str("name")
        if not NAME_PATTERN.match(name):
            raise view.error(
                "name", f"{name!r} must be lower-case letters, digits, '_', '.', '-' (max 64)"
            )
        if name in seen:
            raise view.error("name", f"localizer name {name!r} is used twice")
        seen.add(name)
        plugin = view.get_str("plugin")
        options = {k: v for k, v in view.data.items() if k not in ("name", "plugin")}
        if plugin in ODOMETRY_PLUGINS:
            given = options.setdefault("profile", can_profile)
            if not isinstance(given, str) or _profile_ref(base_dir, given) != can_profile:
                raise view.error("profile", f"{given!r} differs from can.profile {can_profile!r}")
            options["profile"] = can_profile
        if plugin == ZENOH_REMOTE_PLUGIN and zenoh_config is not None:
            options.setdefault("zenoh_config", str(zenoh_config))
        specs.append(
            LocalizerSpec(
                name=name,
                plugin=plugin,
                options=options,
                base_dir=base_dir,
                source=f"{view.origin()}: {view.prefix}",
            )
        )
    return tuple(specs)


def _parse_imu(view: ConfigView, can: CanConfig, localizers: Sequence[LocalizerSpec]) -> ImuConfig:
    view.check_known({f.name for f in dataclasses.fields(ImuConfig)})
    device = view.get_str("device", "off")
    if device not in IMU_DEVICES and not device.startswith("/"):
        known = ", ".join(IMU_DEVICES)
        raise view.error("device", f"must be {known} or a hidraw node path, got {device!r}")
    if device == "sim" and not can.simulator:
        raise view.error("device", "the simulated IMU needs the simulated chair (can.simulator)")
    readers = [s.name for s in localizers if s.plugin in IMU_PLUGINS]
    if readers and device == "off":
        raise view.error(
            "device", f"localizer {readers[0]!r} reads the IMU: set imu.device (auto, a path, sim)"
        )
    angles = {n: view.get_float(n, 0.0) for n in ("roll_rad", "pitch_rad", "yaw_rad")}
    for name, value in angles.items():
        if abs(value) > math.pi:
            raise view.error(name, f"must be within [-pi, pi], got {value}")
    stale_s = view.get_float("stale_s", 0.1, positive=True, max=10.0)
    return ImuConfig(device=device, stale_s=stale_s, **angles)


def _parse_route(
    view: ConfigView, localizers: Sequence[LocalizerSpec], base_dir: Path
) -> RouteConfig:
    view.check_known({"map", "file", "start_index"})
    start_index = view.get_int("start_index", 0, min=0)
    has_map, has_file = "map" in view.data, "file" in view.data
    if has_map and has_file:
        raise view.error("file", "give either route.map or route.file, not both")
    if has_file:
        return RouteConfig(None, _resolve(base_dir, view.get_str("file")), start_index)
    if has_map:
        name = view.get_str("map")
        spec = next((s for s in localizers if s.name == name), None)
        if spec is None:
            known = ", ".join(s.name for s in localizers)
            raise view.error("map", f"no [[localizer]] named {name!r} (known: {known})")
        if "map" not in spec.options:
            raise view.error("map", f"localizer {name!r} has no 'map' file to take the line from")
        return RouteConfig(name, None, start_index)
    with_map = [s.name for s in localizers if "map" in s.options]
    if not with_map:
        raise view.error("file", "no route: set route.file, or add a [[localizer]] with a map")
    return RouteConfig(with_map[0], None, start_index)


def _parse_control(view: ConfigView) -> ControlConfig:
    view.check_known({"rate_hz", "max_pose_age_s", "status_rate_hz"})
    return ControlConfig(
        rate_hz=view.get_float("rate_hz", min=1.0, max=1000.0),
        max_pose_age_s=view.get_float("max_pose_age_s", positive=True, max=5.0),
        status_rate_hz=view.get_float("status_rate_hz", positive=True, max=100.0),
    )


def _parse_limits(view: ConfigView) -> dict[str, float]:
    for key in view.data:
        if key in LIMIT_FIELDS and key not in TIGHTENABLE_LIMITS:
            raise view.error(key, "is a property of the drive profile, not settable per robot")
    view.check_known(TIGHTENABLE_LIMITS)
    return {key: view.get_float(key, positive=True) for key in view.data}
