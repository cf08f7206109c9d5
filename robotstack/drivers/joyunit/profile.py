"""Joy Unit protocol profiles: a DBC file (cantools) plus a TOML file mapping roles to its
messages and signals, and the drive's geometry and limits.

The unit's CAN layout is not public, so nothing of it is code: a profile says which message
carries the command, the wheel feedback, the status and the battery voltage, which signal plays
which role, in which unit, and how often each frame is sent. ``load_profile("joyunit-x")`` loads a
built-in profile from ``profiles/``; any other argument is a path to a profile TOML whose ``dbc``
key is resolved against the TOML's folder. Every error names the file, the message and the signal.

A *receive-only* profile has only ``[profile]``, ``[feedback]`` and ``[geometry]``: it serves
odometry, monitoring, recording and replay of any vehicle's CAN; the control tables
(``[command]``, ``[status]``, ``[limits]``) come together or not at all, and reading one of them
from a receive-only profile raises :class:`ConfigError` naming what is missing.
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cantools
import cantools.database
from can.typechecking import CanFilter
from cantools.errors import Error as CantoolsError

from robotstack.config import ConfigView, load_toml
from robotstack.errors import ConfigError
from robotstack.motion_limits import FIELDS as LIMIT_FIELDS
from robotstack.motion_limits import MotionLimits

PROFILES_DIR = Path(__file__).parent / "profiles"
DEFAULT_PROFILE = "joyunit-x"

#: Wheel speed units: factor to m/s of surface speed, or to rad/s of wheel rotation.
LINEAR_UNITS: dict[str, float] = {"m/s": 1.0, "mm/s": 1e-3, "km/h": 1.0 / 3.6}
ANGULAR_UNITS: dict[str, float] = {"rad/s": 1.0, "rpm": math.tau / 60.0}
#: How DBC files spell those units (lower case) besides the names above.
_UNIT_SPELLINGS: dict[str, str] = {
    "mps": "m/s",
    "m/sec": "m/s",
    "mm/sec": "mm/s",
    "kph": "km/h",
    "kmh": "km/h",
    "km/hr": "km/h",
    "kmph": "km/h",
    "rad/sec": "rad/s",
    "1/min": "rpm",
    "r/min": "rpm",
    "rev/min": "rpm",
    "u/min": "rpm",
}
#: The control tables: a profile has all of them (it can drive) or none (receive-only).
CONTROL_TABLES = ("command", "status", "limits")
#: Wheel radius assumed by a receive-only profile with linear-unit feedback that gives none: it
#: cancels out (feedback is turned into rotation with it and back into distance with it).
NOMINAL_RADIUS_M = 1.0
_DRIVING = "driving (joyunit drive, joyunit sim, navigate)"


class CommandMode(enum.Enum):
    """How the command frame carries motion: per-wheel speeds or a body twist (v, omega)."""

    WHEEL_SPEED = "wheel_speed"
    TWIST = "twist"


class FeedbackKind(enum.Enum):
    """What the feedback frame carries: cumulative encoder counters or wheel speeds."""

    ENCODER_COUNTS = "encoder_counts"
    WHEEL_SPEED = "wheel_speed"


class ChecksumAlgorithm(enum.Enum):
    """Checksum over every payload byte but the checksum's own (8-bit sum or xor)."""

    SUM8 = "sum8"
    XOR8 = "xor8"


@dataclass(frozen=True)
class Geometry:
    """Drive geometry. Multipliers calibrate the nominal radius per wheel and the track (as in
    ros2_control's diff_drive_controller); ``counts_per_rev`` is per motor revolution and
    ``gear_ratio`` motor revolutions per wheel revolution (encoder profiles only)."""

    wheel_radius_m: float
    track_width_m: float
    left_radius_multiplier: float = 1.0
    right_radius_multiplier: float = 1.0
    track_multiplier: float = 1.0
    counts_per_rev: int | None = None
    gear_ratio: float = 1.0

    @property
    def left_radius_m(self) -> float:
        """Calibrated left wheel radius (m)."""
        return self.wheel_radius_m * self.left_radius_multiplier

    @property
    def right_radius_m(self) -> float:
        """Calibrated right wheel radius (m)."""
        return self.wheel_radius_m * self.right_radius_multiplier

    @property
    def track_m(self) -> float:
        """Calibrated track width (m): distance between the wheel contact points."""
        return self.track_width_m * self.track_multiplier

    @property
    def counts_per_wheel_rev(self) -> float | None:
        """Encoder counts per wheel revolution, or None for a wheel-speed profile."""
        if self.counts_per_rev is None:
            return None
        return self.counts_per_rev * self.gear_ratio


@dataclass(frozen=True)
class CommandRole:
    """The command frame. ``first``/``second`` are the left/right wheel signals (wheel_speed mode)
    or the linear/angular signals (twist mode, in m/s and rad/s)."""

    message: cantools.database.Message
    mode: CommandMode
    first: str
    second: str
    unit: str
    enable: str | None
    alive_counter: str | None
    checksum: str | None
    checksum_algorithm: ChecksumAlgorithm | None
    checksum_byte: int | None
    cycle_time_s: float
    left_sign: int
    right_sign: int

    @property
    def counter_modulus(self) -> int:
        """Number of distinct alive-counter values (1 when there is no counter)."""
        if self.alive_counter is None:
            return 1
        return 1 << int(self.message.get_signal_by_name(self.alive_counter).length)


@dataclass(frozen=True)
class FeedbackRole:
    """The wheel feedback frame: counters (wrapping at ``counter_bits``) or speeds in ``unit``.
    ``max_plausible_speed_m_s`` bounds wheel surface speeds odometry believes (its gate)."""

    message: cantools.database.Message
    kind: FeedbackKind
    left: str
    right: str
    unit: str | None
    counter_bits: int | None
    cycle_time_s: float
    left_sign: int
    right_sign: int
    max_plausible_speed_m_s: float

    @property
    def count_modulus(self) -> int | None:
        """Counter modulus (2**bits), None for a wheel-speed profile."""
        return None if self.counter_bits is None else 1 << self.counter_bits


@dataclass(frozen=True)
class StatusRole:
    """The status / heartbeat frame and the meaning of its state values."""

    message: cantools.database.Message
    state: str
    fault: str | None
    estop: str | None
    cycle_time_s: float
    ready_state: int
    host_control_state: int
    fault_state: int


@dataclass(frozen=True)
class BatteryRole:
    """Where the battery voltage (V) is; ``cycle_time_s`` is None when it rides on another
    frame's cycle (e.g. inside the status frame)."""

    message: cantools.database.Message
    signal: str
    cycle_time_s: float | None


@dataclass(frozen=True)
class ControlRoles:
    """What driving needs besides feedback: the command and status frames and the limits."""

    command: CommandRole
    status: StatusRole
    limits: MotionLimits


@dataclass(frozen=True)
class Profile:
    """A loaded, checked protocol profile. ``control`` is None for a receive-only profile;
    ``warnings`` are what loading noticed without refusing (printed by the commands)."""

    name: str
    description: str
    source: Path
    dbc_path: Path
    verified: bool
    database: cantools.database.Database
    feedback: FeedbackRole
    battery: BatteryRole | None
    geometry: Geometry
    control: ControlRoles | None
    warnings: tuple[str, ...] = ()

    def require_control(self, purpose: str) -> ControlRoles:
        """The control tables, or :class:`ConfigError` saying that ``purpose`` needs them."""
        if self.control is None:
            tables = ", ".join(f"[{t}]" for t in CONTROL_TABLES)
            raise ConfigError(
                f"profile {self.name!r} is receive-only: {purpose} needs {tables} "
                "(it serves odometry, monitor, record and replay as it is)",
                source=str(self.source),
            )
        return self.control

    @property
    def command(self) -> CommandRole:
        """The command frame (:class:`ConfigError` for a receive-only profile)."""
        return self.require_control(_DRIVING).command

    @property
    def status(self) -> StatusRole:
        """The status frame (:class:`ConfigError` for a receive-only profile)."""
        return self.require_control(_DRIVING).status

    @property
    def limits(self) -> MotionLimits:
        """Motion limits (:class:`ConfigError` for a receive-only profile)."""
        return self.require_control(_DRIVING).limits

    def _role_messages(self) -> list[cantools.database.Message]:
        messages = [self.feedback.message]
        if self.control is not None:
            messages.append(self.control.status.message)
        if self.battery is not None:
            messages.append(self.battery.message)
        return messages

    @property
    def host_rx_ids(self) -> tuple[int, ...]:
        """Arbitration IDs the host receives (feedback, status, battery), sorted."""
        return tuple(sorted({m.frame_id for m in self._role_messages()}))

    @property
    def all_ids(self) -> tuple[int, ...]:
        """Every arbitration ID the profile names, sorted."""
        ids = set(self.host_rx_ids)
        if self.control is not None:
            ids.add(self.control.command.message.frame_id)
        return tuple(sorted(ids))

    @property
    def all_keys(self) -> frozenset[tuple[int, bool]]:
        """Every (arbitration ID, extended) the profile names."""
        messages = self._role_messages()
        if self.control is not None:
            messages.append(self.control.command.message)
        return frozenset(message_key(m) for m in messages)

    def is_extended(self, frame_id: int) -> bool:
        """Whether ``frame_id`` is a 29-bit ID in this profile."""
        return bool(self.database.get_message_by_frame_id(frame_id).is_extended_frame)

    def can_filters(self, ids: tuple[int, ...]) -> list[CanFilter]:
        """python-can receive filters (exact match) for ``ids``, for kernel-side filtering."""
        filters: list[CanFilter] = []
        for frame_id in ids:
            extended = self.is_extended(frame_id)
            mask = 0x1FFFFFFF if extended else 0x7FF
            filters.append({"can_id": frame_id, "can_mask": mask, "extended": extended})
        return filters

    def with_calibration(
        self,
        *,
        left_radius_multiplier: float | None = None,
        right_radius_multiplier: float | None = None,
        track_multiplier: float | None = None,
    ) -> Profile:
        """A copy with other calibration multipliers (None keeps the profile's value)."""
        old = self.geometry
        geometry = replace(
            old,
            left_radius_multiplier=_keep(left_radius_multiplier, old.left_radius_multiplier),
            right_radius_multiplier=_keep(right_radius_multiplier, old.right_radius_multiplier),
            track_multiplier=_keep(track_multiplier, old.track_multiplier),
        )
        return replace(self, geometry=geometry)


def _keep(value: float | None, default: float) -> float:
    return default if value is None else value


def message_key(message: cantools.database.Message) -> tuple[int, bool]:
    """(arbitration ID, extended): 0x123 as an 11-bit and as a 29-bit ID are different frames."""
    return (int(message.frame_id), bool(message.is_extended_frame))


#: What cantools raises for values a message cannot hold (a range, or a raw bit width).
ENCODE_ERRORS = (CantoolsError, OverflowError, ValueError, struct.error)


def neutral_values(message: cantools.database.Message) -> dict[str, float]:
    """Every signal of ``message`` at 0, or at its nearest range bound."""
    values: dict[str, float] = {}
    for signal in message.signals:
        value = 0.0
        if signal.minimum is not None:
            value = max(value, float(signal.minimum))
        if signal.maximum is not None:
            value = min(value, float(signal.maximum))
        values[signal.name] = value
    return values


def builtin_profiles() -> list[str]:
    """Names of the profiles shipped in ``profiles/``."""
    return sorted(path.stem for path in PROFILES_DIR.glob("*.toml"))


def load_profile(name_or_path: str | Path) -> Profile:
    """Load a built-in profile by name (``joyunit-x``) or a profile TOML by path.

    Raises :class:`ConfigError` naming the file, key, message and signal of any problem.
    """
    text = str(name_or_path)
    builtin = PROFILES_DIR / f"{text}.toml"
    if isinstance(name_or_path, str) and "/" not in text and builtin.is_file():
        path = builtin
    else:
        path = Path(name_or_path)
        if not path.is_file():
            known = ", ".join(builtin_profiles())
            raise ConfigError(
                f"no such profile file or built-in profile (built-in: {known})", source=text
            )
    return _parse(path, load_toml(path))


_PROFILE_KEYS = frozenset(
    {"profile", "command", "feedback", "status", "battery", "geometry", "limits"}
)


def _parse(path: Path, data: dict[str, Any]) -> Profile:
    root = ConfigView(data, source=str(path))
    root.check_known(_PROFILE_KEYS)
    meta = root.table("profile", required=True)
    meta.check_known({"name", "description", "dbc", "verified", "strict"})
    dbc_path = Path(meta.get_str("dbc"))
    if not dbc_path.is_absolute():
        dbc_path = path.parent / dbc_path
    database = _load_dbc(dbc_path, meta, strict=meta.get_bool("strict", True))
    resolver = _Resolver(database, dbc_path, root)
    warnings: list[str] = []
    present = [t for t in CONTROL_TABLES if t in data]
    if present and len(present) < len(CONTROL_TABLES):
        missing = ", ".join(f"[{t}]" for t in CONTROL_TABLES if t not in data)
        raise root.error(
            present[0],
            f"the control tables come together: missing {missing} (or remove "
            f"{', '.join(f'[{t}]' for t in present)} for a receive-only profile)",
        )
    command = _parse_command(root.table("command"), resolver, warnings) if present else None
    if command is not None:
        _check_command_encodes(root.table("command"), resolver, command)
    limits_view = root.table("limits")
    limits = _parse_limits(limits_view) if present else None
    feedback_view = root.table("feedback", required=True)
    feedback = _parse_feedback(feedback_view, resolver, limits, warnings)
    radius_optional = command is None and feedback.unit in LINEAR_UNITS
    geometry_view = root.table("geometry", required=True)
    geometry = _parse_geometry(geometry_view, radius_optional=radius_optional)
    if radius_optional and "wheel_radius_m" in geometry_view.data:
        warnings.append(
            f"{path}: geometry.wheel_radius_m has no effect: the feedback is in "
            f"{feedback.unit}, a surface speed, and the profile sends no commands"
        )
    if feedback.kind is FeedbackKind.ENCODER_COUNTS and geometry.counts_per_rev is None:
        raise root.error("geometry.counts_per_rev", "needed by an encoder_counts feedback")
    control = None
    if command is not None and limits is not None:
        for key, timeout_s, cycle_s, what in (
            ("feedback_watchdog_s", limits.feedback_watchdog_s, feedback.cycle_time_s, "feedback"),
            ("command_timeout_s", limits.command_timeout_s, command.cycle_time_s, "command"),
        ):
            if timeout_s < 2 * cycle_s:
                raise limits_view.error(
                    key, f"must be at least twice the {what} cycle ({cycle_s} s)"
                )
        status = _parse_status(root.table("status"), resolver)
        control = ControlRoles(command, status, limits)
    battery_view = root.table("battery")
    battery = _parse_battery(battery_view, resolver) if battery_view.data else None
    _check_role_ids(root, resolver, feedback, control, battery)
    return Profile(
        name=meta.get_str("name"),
        description=meta.get_str("description", ""),
        source=path,
        dbc_path=dbc_path,
        verified=meta.get_bool("verified", False),
        database=database,
        feedback=feedback,
        battery=battery,
        geometry=geometry,
        control=control,
        warnings=tuple(warnings),
    )


def _check_role_ids(
    root: ConfigView,
    resolver: _Resolver,
    feedback: FeedbackRole,
    control: ControlRoles | None,
    battery: BatteryRole | None,
) -> None:
    """Every role's frame must be the only message of its ID in the DBC, and the frames the host
    receives must differ from the feedback and from the command."""
    roles: list[tuple[str, cantools.database.Message]] = [("feedback.message", feedback.message)]
    if control is not None:
        roles.append(("status.message", control.status.message))
    if battery is not None:
        roles.append(("battery.message", battery.message))
    for key, message in roles[1:]:
        if message_key(message) == message_key(feedback.message):
            raise root.error(key, "must differ from feedback.message")
    if control is not None:
        command = control.command.message
        if any(message_key(m) == message_key(command) for _, m in roles):
            raise root.error("command.message", "must not be a message the host receives")
        roles.append(("command.message", command))
    for key, message in roles:
        others = [
            m.name
            for m in resolver.database.messages
            if m is not message and message_key(m) == message_key(message)
        ]
        if others:
            raise root.error(
                key,
                f"message {message.name!r} shares ID 0x{message.frame_id:x} with "
                f"{', '.join(others)} in {resolver.dbc.name}: frames of that ID are ambiguous",
            )


def _load_dbc(dbc_path: Path, meta: ConfigView, *, strict: bool) -> cantools.database.Database:
    if not dbc_path.is_file():
        raise meta.error("dbc", f"DBC file not found: {dbc_path}")
    hint = "" if not strict else " (a full vehicle DBC may need strict = false in [profile])"
    try:
        database = cantools.database.load_file(str(dbc_path), database_format="dbc", strict=strict)
    except CantoolsError as exc:
        raise ConfigError(f"cannot parse DBC: {exc}{hint}", source=str(dbc_path)) from exc
    except ValueError as exc:  # cantools reports overlapping signals etc. as ValueError
        raise ConfigError(f"invalid DBC: {exc}{hint}", source=str(dbc_path)) from exc
    assert isinstance(database, cantools.database.Database)
    return database


class _Resolver:
    """Looks messages and signals up in the DBC; errors name TOML key, DBC, message, signal."""

    def __init__(self, database: cantools.database.Database, dbc: Path, root: ConfigView):
        self.database = database
        self.dbc = dbc
        self.root = root

    def message(self, view: ConfigView) -> cantools.database.Message:
        name = view.get_str("message")
        try:
            return self.database.get_message_by_name(name)
        except KeyError:
            known = ", ".join(m.name for m in self.database.messages)
            raise view.error(
                "message", f"message {name!r} is not in {self.dbc.name} (known: {known})"
            ) from None

    def signal(
        self, view: ConfigView, key: str, message: cantools.database.Message, *, optional: bool
    ) -> str | None:
        if optional and key not in view.data:
            return None
        name = view.get_str(key)
        try:
            message.get_signal_by_name(name)
        except KeyError:
            known = ", ".join(s.name for s in message.signals)
            raise view.error(
                key,
                f"signal {name!r} is not in message {message.name!r} of {self.dbc.name} "
                f"(known: {known})",
            ) from None
        return name

    def required(self, view: ConfigView, key: str, message: cantools.database.Message) -> str:
        name = self.signal(view, key, message, optional=False)
        assert name is not None
        return name


def _sign(view: ConfigView, key: str) -> int:
    value = view.get_int(key, 1)
    if value not in (-1, 1):
        raise view.error(key, f"must be 1 or -1, got {value}")
    return value


def _cycle(view: ConfigView, key: str = "cycle_time_s") -> float:
    return view.get_float(key, positive=True, max=10.0)


def _unit(view: ConfigView, key: str, default: str | None = None) -> str:
    unit = view.get_str(key, default)
    if unit not in LINEAR_UNITS and unit not in ANGULAR_UNITS:
        known = ", ".join([*LINEAR_UNITS, *ANGULAR_UNITS])
        raise view.error(key, f"unknown speed unit {unit!r} (known: {known})")
    return unit


def _check_signal_unit(
    view: ConfigView,
    key: str,
    *,
    message: cantools.database.Message,
    name: str,
    unit: str,
    warnings: list[str],
) -> None:
    """The DBC's unit string of signal ``name`` against the profile's ``unit``: a known unit that
    differs is an error, an unknown spelling a warning, no unit string nothing."""
    dbc_unit = (message.get_signal_by_name(name).unit or "").strip()
    if not dbc_unit:
        return
    spelled = dbc_unit.lower()
    known = spelled if spelled in (*LINEAR_UNITS, *ANGULAR_UNITS) else _UNIT_SPELLINGS.get(spelled)
    where = f"signal {name!r} of message {message.name!r}"
    if known is None:
        warnings.append(
            f"{view.source}: {view.prefix}.{key}: {where} has DBC unit {dbc_unit!r}, "
            f"which robotstack does not know; the profile says {unit!r}"
        )
    elif known != unit:
        raise view.error(
            "unit", f"is {unit!r} but the DBC gives {where} the unit {dbc_unit!r} ({known})"
        )


def _checksum_byte(view: ConfigView, message: cantools.database.Message, name: str) -> int:
    signal = message.get_signal_by_name(name)
    where = f"signal {name!r} of message {message.name!r}"
    if signal.length != 8 or signal.is_signed or signal.scale != 1 or signal.offset != 0:
        raise view.error("checksum", f"{where} must be an unsigned raw 8-bit signal")
    lsb = signal.start if signal.byte_order == "little_endian" else signal.start - 7
    if lsb % 8 != 0 or lsb < 0:
        raise view.error("checksum", f"{where} must occupy one whole byte")
    return lsb // 8


def _parse_command(view: ConfigView, resolver: _Resolver, warnings: list[str]) -> CommandRole:
    view.check_known(
        {
            "message",
            "mode",
            "left",
            "right",
            "linear",
            "angular",
            "unit",
            "enable",
            "alive_counter",
            "checksum",
            "checksum_algorithm",
            "cycle_time_s",
            "left_sign",
            "right_sign",
        }
    )
    message = resolver.message(view)
    mode_text = view.get_str("mode")
    try:
        mode = CommandMode(mode_text)
    except ValueError:
        raise view.error("mode", f"must be wheel_speed or twist, got {mode_text!r}") from None
    if mode is CommandMode.WHEEL_SPEED:
        first, second = (resolver.required(view, k, message) for k in ("left", "right"))
        unit = _unit(view, "unit")
        for key, name in (("left", first), ("right", second)):
            _check_signal_unit(view, key, message=message, name=name, unit=unit, warnings=warnings)
    else:
        first, second = (resolver.required(view, k, message) for k in ("linear", "angular"))
        unit = "m/s"
    checksum = resolver.signal(view, "checksum", message, optional=True)
    algorithm = None
    checksum_byte = None
    if checksum is not None:
        text = view.get_str("checksum_algorithm")
        try:
            algorithm = ChecksumAlgorithm(text)
        except ValueError:
            raise view.error("checksum_algorithm", f"must be sum8 or xor8, got {text!r}") from None
        checksum_byte = _checksum_byte(view, message, checksum)
    return CommandRole(
        message=message,
        mode=mode,
        first=first,
        second=second,
        unit=unit,
        enable=resolver.signal(view, "enable", message, optional=True),
        alive_counter=resolver.signal(view, "alive_counter", message, optional=True),
        checksum=checksum,
        checksum_algorithm=algorithm,
        checksum_byte=checksum_byte,
        cycle_time_s=_cycle(view),
        left_sign=_sign(view, "left_sign"),
        right_sign=_sign(view, "right_sign"),
    )


def _check_command_encodes(view: ConfigView, resolver: _Resolver, role: CommandRole) -> None:
    """The command frame must hold a stop (0 in both motion signals, every other signal at
    :func:`neutral_values`) and each motion signal's DBC range bounds, which the codec clamps
    to: a DBC whose range leaves out 0, or whose raw bit width or scale cannot hold its range,
    is refused here instead of failing in the control loop."""
    message = role.message
    keys = ("left", "right") if role.mode is CommandMode.WHEEL_SPEED else ("linear", "angular")
    stop = {**neutral_values(message), role.first: 0.0, role.second: 0.0}
    for key, name in zip(keys, (role.first, role.second), strict=True):
        signal = message.get_signal_by_name(name)
        low, high = signal.minimum, signal.maximum
        where = f"signal {name!r} of {message.name!r} in {resolver.dbc.name}"
        if (low is not None and low > 0) or (high is not None and high < 0):
            raise view.error(
                key, f"{where} ranges over [{low}, {high}], which leaves out 0 (a stop)"
            )
        for value in (0.0, low, high):
            if value is None:
                continue
            try:
                message.encode({**stop, name: float(value)}, scaling=True, strict=True)
            except ENCODE_ERRORS as exc:
                what = "a stop" if value == 0 else f"its range bound {value}"
                raise view.error(key, f"{where} cannot encode {what}: {exc}") from None


def _parse_feedback(
    view: ConfigView, resolver: _Resolver, limits: MotionLimits | None, warnings: list[str]
) -> FeedbackRole:
    view.check_known(
        {
            "message",
            "kind",
            "left",
            "right",
            "unit",
            "cycle_time_s",
            "left_sign",
            "right_sign",
            "max_plausible_speed_m_s",
        }
    )
    message = resolver.message(view)
    kind_text = view.get_str("kind")
    try:
        kind = FeedbackKind(kind_text)
    except ValueError:
        raise view.error(
            "kind", f"must be encoder_counts or wheel_speed, got {kind_text!r}"
        ) from None
    left = resolver.required(view, "left", message)
    right = resolver.required(view, "right", message)
    bits = None
    unit = None
    if kind is FeedbackKind.ENCODER_COUNTS:
        lengths = set()
        for key, name in (("left", left), ("right", right)):
            signal = message.get_signal_by_name(name)
            if signal.is_signed or signal.scale != 1 or signal.offset != 0 or signal.is_float:
                raise view.error(
                    key,
                    f"counter signal {name!r} of message {message.name!r} must be an unsigned "
                    "raw integer",
                )
            lengths.add(int(signal.length))
        if len(lengths) != 1:
            raise view.error("right", "left and right counters must have the same bit width")
        bits = lengths.pop()
    else:
        unit = _unit(view, "unit")
        for key, name in (("left", left), ("right", right)):
            _check_signal_unit(view, key, message=message, name=name, unit=unit, warnings=warnings)
    if "max_plausible_speed_m_s" in view.data or limits is None:
        plausible = view.get_float("max_plausible_speed_m_s", positive=True)
    else:
        plausible = limits.max_wheel_speed_m_s
    return FeedbackRole(
        message=message,
        kind=kind,
        left=left,
        right=right,
        unit=unit,
        counter_bits=bits,
        cycle_time_s=_cycle(view),
        left_sign=_sign(view, "left_sign"),
        right_sign=_sign(view, "right_sign"),
        max_plausible_speed_m_s=plausible,
    )


def _parse_status(view: ConfigView, resolver: _Resolver) -> StatusRole:
    view.check_known({"message", "state", "fault", "estop", "cycle_time_s", "states"})
    message = resolver.message(view)
    states = view.table("states", required=True)
    states.check_known({"ready", "host_control", "fault"})
    return StatusRole(
        message=message,
        state=resolver.required(view, "state", message),
        fault=resolver.signal(view, "fault", message, optional=True),
        estop=resolver.signal(view, "estop", message, optional=True),
        cycle_time_s=_cycle(view),
        ready_state=states.get_int("ready", min=0),
        host_control_state=states.get_int("host_control", min=0),
        fault_state=states.get_int("fault", min=0),
    )


def _parse_battery(view: ConfigView, resolver: _Resolver) -> BatteryRole:
    view.check_known({"message", "signal", "cycle_time_s"})
    message = resolver.message(view)
    cycle = _cycle(view) if "cycle_time_s" in view.data else None
    return BatteryRole(message, resolver.required(view, "signal", message), cycle)


def _parse_geometry(view: ConfigView, *, radius_optional: bool) -> Geometry:
    view.check_known(
        {
            "wheel_radius_m",
            "track_width_m",
            "left_radius_multiplier",
            "right_radius_multiplier",
            "track_multiplier",
            "counts_per_rev",
            "gear_ratio",
        }
    )
    counts = view.get_int("counts_per_rev", min=1) if "counts_per_rev" in view.data else None
    return Geometry(
        wheel_radius_m=view.get_float(
            "wheel_radius_m", NOMINAL_RADIUS_M if radius_optional else None, positive=True, max=2.0
        ),
        track_width_m=view.get_float("track_width_m", positive=True, max=5.0),
        left_radius_multiplier=view.get_float("left_radius_multiplier", 1.0, min=0.5, max=1.5),
        right_radius_multiplier=view.get_float("right_radius_multiplier", 1.0, min=0.5, max=1.5),
        track_multiplier=view.get_float("track_multiplier", 1.0, min=0.5, max=1.5),
        counts_per_rev=counts,
        gear_ratio=view.get_float("gear_ratio", 1.0, positive=True),
    )


def _parse_limits(view: ConfigView) -> MotionLimits:
    view.check_known(set(LIMIT_FIELDS))
    values = {key: view.get_float(key, positive=True) for key in LIMIT_FIELDS}
    return view.build(MotionLimits, **values)
