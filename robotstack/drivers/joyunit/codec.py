"""Encode and decode Joy Unit frames of any profile with cantools.

Host side: :meth:`ProfileCodec.encode_command` and :meth:`ProfileCodec.decode` (feedback, status,
battery). Unit side (the simulator): :meth:`ProfileCodec.decode_command` and the ``encode_*``
feedback and status methods. A frame that cannot be used (wrong length, undecodable, a value
outside the DBC range, a bad checksum) raises :class:`MalformedFrameError`, which names the
message and signal; callers count it and go on. Only the signals the profile uses are checked
and returned: a bad value in a signal nobody reads does not drop the frame.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import can
import cantools.database

from robotstack.clock import seconds_to_ns
from robotstack.drivers.joyunit.feedback import (
    BatteryReading,
    DriveStatus,
    WheelCommand,
    WheelFeedback,
)
from robotstack.drivers.joyunit.profile import (
    ANGULAR_UNITS,
    ENCODE_ERRORS,
    LINEAR_UNITS,
    ChecksumAlgorithm,
    CommandMode,
    FeedbackKind,
    Profile,
    message_key,
    neutral_values,
)
from robotstack.errors import InputError

Decoded = WheelFeedback | DriveStatus | BatteryReading


class MalformedFrameError(InputError):
    """A frame of a known ID that cannot be used."""


def wheels_from_twist(v_m_s: float, omega_rad_s: float, track_m: float) -> tuple[float, float]:
    """Left/right wheel surface speeds (m/s) of a differential drive moving at (v, omega)."""
    half = 0.5 * omega_rad_s * track_m
    return (v_m_s - half, v_m_s + half)


def twist_from_wheels(left_m_s: float, right_m_s: float, track_m: float) -> tuple[float, float]:
    """Body (v m/s, omega rad/s) of a differential drive with the given wheel surface speeds."""
    return (0.5 * (left_m_s + right_m_s), (right_m_s - left_m_s) / track_m)


def checksum8(data: bytes | bytearray, skip_byte: int, algorithm: ChecksumAlgorithm) -> int:
    """8-bit checksum of ``data`` leaving out byte ``skip_byte``."""
    others = [b for i, b in enumerate(data) if i != skip_byte]
    if algorithm is ChecksumAlgorithm.SUM8:
        return sum(others) & 0xFF
    value = 0
    for byte in others:
        value ^= byte
    return value


def _clamp_to_signal(message: cantools.database.Message, name: str, value: float) -> float:
    signal = message.get_signal_by_name(name)
    if signal.minimum is not None:
        value = max(value, float(signal.minimum))
    if signal.maximum is not None:
        value = min(value, float(signal.maximum))
    return value


class ProfileCodec:
    """Frame encoder/decoder for one :class:`Profile`."""

    def __init__(self, profile: Profile) -> None:
        self.profile = profile
        self._by_key: dict[tuple[int, bool], cantools.database.Message] = {
            message_key(m): m for m in profile.database.messages
        }
        self._neutral = {m.frame_id: neutral_values(m) for m in profile.database.messages}
        self._used = _used_signals(profile)
        control = profile.control
        self._feedback_key = message_key(profile.feedback.message)
        self._status_key = None if control is None else message_key(control.status.message)
        self._battery_key = (
            None if profile.battery is None else message_key(profile.battery.message)
        )

    # -- unit conversions ---------------------------------------------------------------

    def _to_unit(self, unit: str, surface_m_s: float, radius_m: float) -> float:
        """A true wheel surface speed (m/s) as the unit wants it in ``unit``."""
        geometry = self.profile.geometry
        if unit in LINEAR_UNITS:
            # The unit turns a surface speed into rotation with its nominal radius.
            return surface_m_s / radius_m * geometry.wheel_radius_m / LINEAR_UNITS[unit]
        return surface_m_s / radius_m / ANGULAR_UNITS[unit]

    def _from_unit_rad_s(self, unit: str, value: float) -> float:
        """A wheel speed reported in ``unit`` as rotation (rad/s)."""
        if unit in LINEAR_UNITS:
            return value * LINEAR_UNITS[unit] / self.profile.geometry.wheel_radius_m
        return value * ANGULAR_UNITS[unit]

    # -- generic ------------------------------------------------------------------------

    def _message_for(self, msg: can.Message) -> cantools.database.Message:
        message = self._by_key.get((msg.arbitration_id, bool(msg.is_extended_id)))
        if message is None:
            raise MalformedFrameError(f"unknown frame ID 0x{msg.arbitration_id:x}")
        return message

    def _decode_values(
        self, msg: can.Message
    ) -> tuple[cantools.database.Message, dict[str, float]]:
        message = self._message_for(msg)
        if msg.is_remote_frame or msg.dlc != message.length or len(msg.data) != message.length:
            raise MalformedFrameError(
                f"wrong length {len(msg.data)} (expected {message.length})", source=message.name
            )
        try:
            raw = message.decode(bytes(msg.data), decode_choices=False, scaling=True)
        except (cantools.database.DecodeError, ValueError) as exc:
            raise MalformedFrameError(f"cannot decode: {exc}", source=message.name) from exc
        if not isinstance(raw, dict):
            raise MalformedFrameError("multiplexed or container frame", source=message.name)
        values: dict[str, float] = {}
        for signal in self._used.get(
            (msg.arbitration_id, bool(msg.is_extended_id)), message.signals
        ):
            value = raw.get(signal.name)
            if not isinstance(value, int | float) or not math.isfinite(value):
                raise MalformedFrameError(
                    "missing or non-numeric", source=message.name, field=signal.name
                )
            low, high = signal.minimum, signal.maximum
            if (low is not None and value < low) or (high is not None and value > high):
                raise MalformedFrameError(
                    f"value {value} outside [{low}, {high}]", source=message.name, field=signal.name
                )
            values[signal.name] = float(value)
        return message, values

    def _encode(self, message: cantools.database.Message, values: Mapping[str, float]) -> bytearray:
        full = dict(self._neutral[message.frame_id])
        full.update(values)
        try:
            return bytearray(message.encode(full, scaling=True, strict=True))
        except ENCODE_ERRORS as exc:
            raise InputError(f"cannot encode: {exc}", source=message.name) from exc

    def _frame(
        self, message: cantools.database.Message, data: bytes | bytearray, stamp_s: float
    ) -> can.Message:
        return can.Message(
            arbitration_id=message.frame_id,
            is_extended_id=bool(message.is_extended_frame),
            data=bytes(data),
            timestamp=stamp_s,
        )

    # -- command ------------------------------------------------------------------------

    def encode_command(
        self,
        v_m_s: float,
        omega_rad_s: float,
        *,
        enable: bool,
        counter: int,
        stamp_s: float = 0.0,
    ) -> can.Message:
        """The command frame for body velocity (v m/s, omega rad/s). Values are clamped to the
        DBC signal ranges; ``counter`` is taken modulo the alive counter's range."""
        role = self.profile.command
        geometry = self.profile.geometry
        message = role.message
        values: dict[str, float] = {}
        if role.mode is CommandMode.WHEEL_SPEED:
            left, right = wheels_from_twist(v_m_s, omega_rad_s, geometry.track_m)
            values[role.first] = role.left_sign * self._to_unit(
                role.unit, left, geometry.left_radius_m
            )
            values[role.second] = role.right_sign * self._to_unit(
                role.unit, right, geometry.right_radius_m
            )
        else:
            values[role.first] = v_m_s
            values[role.second] = omega_rad_s
        for name in (role.first, role.second):
            values[name] = _clamp_to_signal(message, name, values[name])
        if role.enable is not None:
            values[role.enable] = 1.0 if enable else 0.0
        if role.alive_counter is not None:
            values[role.alive_counter] = float(counter % role.counter_modulus)
        data = self._encode(message, values)
        if role.checksum_byte is not None and role.checksum_algorithm is not None:
            data[role.checksum_byte] = checksum8(data, role.checksum_byte, role.checksum_algorithm)
        return self._frame(message, data, stamp_s)

    def decode_command(self, msg: can.Message) -> WheelCommand:
        """Decode a command frame as the unit does: true wheel surface speeds (m/s)."""
        role = self.profile.command
        if msg.arbitration_id != role.message.frame_id:
            raise MalformedFrameError(f"not a command frame: 0x{msg.arbitration_id:x}")
        message, values = self._decode_values(msg)
        if role.checksum_byte is not None and role.checksum_algorithm is not None:
            expected = checksum8(msg.data, role.checksum_byte, role.checksum_algorithm)
            if msg.data[role.checksum_byte] != expected:
                raise MalformedFrameError(
                    "checksum mismatch", source=message.name, field=role.checksum
                )
        geometry = self.profile.geometry
        if role.mode is CommandMode.WHEEL_SPEED:
            left = role.left_sign * values[role.first]
            right = role.right_sign * values[role.second]
            # The unit converts with its own (nominal) geometry.
            left_rad_s = self._from_unit_rad_s(role.unit, left)
            right_rad_s = self._from_unit_rad_s(role.unit, right)
            left_m_s = left_rad_s * geometry.wheel_radius_m
            right_m_s = right_rad_s * geometry.wheel_radius_m
        else:
            left_m_s, right_m_s = wheels_from_twist(
                values[role.first], values[role.second], geometry.track_width_m
            )
        enable = True if role.enable is None else values[role.enable] >= 0.5
        counter = None if role.alive_counter is None else int(values[role.alive_counter])
        return WheelCommand(left_m_s, right_m_s, enable, counter)

    # -- feedback, status, battery (unit side) ----------------------------------------------

    def encode_feedback_counts(self, left: int, right: int, *, stamp_s: float = 0.0) -> can.Message:
        """An encoder feedback frame from forward-positive cumulative counts (wrapped here)."""
        role = self.profile.feedback
        modulus = role.count_modulus
        if modulus is None:
            raise InputError("profile feedback is not encoder_counts", source=self.profile.name)
        values = {
            role.left: float((role.left_sign * left) % modulus),
            role.right: float((role.right_sign * right) % modulus),
        }
        return self._frame(role.message, self._encode(role.message, values), stamp_s)

    def encode_feedback_speeds(
        self, left_rad_s: float, right_rad_s: float, *, stamp_s: float = 0.0
    ) -> can.Message:
        """A wheel-speed feedback frame from forward-positive wheel rotation speeds (rad/s)."""
        role = self.profile.feedback
        if role.unit is None:
            raise InputError("profile feedback is not wheel_speed", source=self.profile.name)
        radius = self.profile.geometry.wheel_radius_m
        values = {}
        for name, sign, rad_s in (
            (role.left, role.left_sign, left_rad_s),
            (role.right, role.right_sign, right_rad_s),
        ):
            reported = self._to_unit(role.unit, rad_s * radius, radius)
            values[name] = _clamp_to_signal(role.message, name, sign * reported)
        return self._frame(role.message, self._encode(role.message, values), stamp_s)

    def encode_status(
        self,
        *,
        state: int,
        fault_code: int = 0,
        estop: bool = False,
        battery_voltage_v: float | None = None,
        stamp_s: float = 0.0,
    ) -> can.Message:
        """A status frame; the battery voltage rides along when it lives in the same message."""
        role = self.profile.status
        values: dict[str, float] = {role.state: float(state)}
        if role.fault is not None:
            values[role.fault] = float(fault_code)
        if role.estop is not None:
            values[role.estop] = 1.0 if estop else 0.0
        battery = self.profile.battery
        if (
            battery is not None
            and battery_voltage_v is not None
            and battery.message.frame_id == role.message.frame_id
        ):
            values[battery.signal] = battery_voltage_v
        return self._frame(role.message, self._encode(role.message, values), stamp_s)

    def encode_battery(self, voltage_v: float, *, stamp_s: float = 0.0) -> can.Message:
        """A separate battery frame."""
        battery = self.profile.battery
        if battery is None:
            raise InputError("profile has no battery role", source=self.profile.name)
        data = self._encode(battery.message, {battery.signal: voltage_v})
        return self._frame(battery.message, data, stamp_s)

    # -- host side decode -----------------------------------------------------------------

    def decode(self, msg: can.Message, stamp_ns: int, original_stamp_ns: int | None) -> Decoded:
        """Decode a frame the host receives (feedback, status or battery).

        ``stamp_ns`` is the frame's stamp on the stack clock. Raises
        :class:`MalformedFrameError` for unknown IDs and unusable frames.
        """
        message, values = self._decode_values(msg)
        profile = self.profile
        key = (msg.arbitration_id, bool(msg.is_extended_id))
        if key == self._feedback_key:
            return self._feedback(values, stamp_ns, original_stamp_ns)
        if key == self._status_key:
            return self._status(values, stamp_ns)
        if profile.battery is not None and key == self._battery_key:
            return BatteryReading(stamp_ns, values[profile.battery.signal])
        raise MalformedFrameError("not a frame the host receives", source=message.name)

    def _feedback(
        self, values: Mapping[str, float], stamp_ns: int, original_stamp_ns: int | None
    ) -> WheelFeedback:
        role = self.profile.feedback
        left = role.left_sign * values[role.left]
        right = role.right_sign * values[role.right]
        if role.kind is FeedbackKind.ENCODER_COUNTS:
            modulus = role.count_modulus
            assert modulus is not None
            return WheelFeedback(
                stamp_ns,
                original_stamp_ns,
                counts=(int(left) % modulus, int(right) % modulus),
                count_modulus=modulus,
            )
        assert role.unit is not None
        speeds = (self._from_unit_rad_s(role.unit, left), self._from_unit_rad_s(role.unit, right))
        return WheelFeedback(stamp_ns, original_stamp_ns, speeds_rad_s=speeds)

    def _status(self, values: Mapping[str, float], stamp_ns: int) -> DriveStatus:
        role = self.profile.status
        state = int(values[role.state])
        battery = self.profile.battery
        voltage = None
        if battery is not None and battery.message.frame_id == role.message.frame_id:
            voltage = values[battery.signal]
        return DriveStatus(
            stamp_ns=stamp_ns,
            state=state,
            fault_code=0 if role.fault is None else int(values[role.fault]),
            estop=False if role.estop is None else values[role.estop] >= 0.5,
            host_control=state == role.host_control_state,
            faulted=state == role.fault_state,
            battery_voltage_v=voltage,
        )


def _used_signals(profile: Profile) -> dict[tuple[int, bool], list[cantools.database.Signal]]:
    """The signals each role's message contributes, by message key."""
    names: dict[cantools.database.Message, set[str]] = {}
    feedback = profile.feedback
    names.setdefault(feedback.message, set()).update((feedback.left, feedback.right))
    if profile.battery is not None:
        names.setdefault(profile.battery.message, set()).add(profile.battery.signal)
    control = profile.control
    if control is not None:
        status = control.status
        names.setdefault(status.message, set()).update(
            n for n in (status.state, status.fault, status.estop) if n is not None
        )
        command = control.command
        names.setdefault(command.message, set()).update(
            n
            for n in (
                command.first,
                command.second,
                command.enable,
                command.alive_counter,
                command.checksum,
            )
            if n is not None
        )
    return {
        message_key(message): [s for s in message.signals if s.name in used]
        for message, used in names.items()
    }


def frame_stamp_ns(msg: can.Message) -> int:
    """A python-can frame's own stamp (float seconds in its clock domain) as integer ns."""
    return seconds_to_ns(msg.timestamp)
