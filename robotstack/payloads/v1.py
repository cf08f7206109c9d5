"""Version 1 of the key space's payloads (keys under ``robotstack/@v1/<robot>/``,
:mod:`robotstack.keyspace`): UTF-8 JSON objects, their schemas msgspec structs.

=====================  ===================================================================
key                    payload
=====================  ===================================================================
``localizer/<name>/    :class:`Estimate`
pose``
``odometry``           :class:`Estimate` (frame ``odom``)
``map_to_odom``        :class:`MapToOdom`: the selector's correction, when it changes
``selection``          ``{stamp_ns, status, selected, valid, v, ...}`` (the runtime's
                       selection record, :func:`encode_json`)
``status``             ``{stamp_ns, state, faults, speeds, ...}`` (:func:`encode_json`)
``diagnostics``        :class:`Diagnostic`
``cmd/setpoint``       :class:`Setpoint` (accepted)
``remote/<name>/pose`` :class:`Estimate` from a localizer on another machine (accepted)
=====================  ===================================================================

A struct's fields are the payload's keys in the order they are written. ``stamp_ns`` is in the
SENDER's clock domain: a receiver maps it into its own stack clock at its boundary
(:class:`robotstack.clock.StampMapper`).

Encoding: a struct goes through :func:`msgspec.to_builtins` and the standard library's JSON
writer (compact separators, ASCII escapes, Python's float spelling, non-finite numbers as
``null``), so the bytes are the ones version 1 always had; msgspec's own JSON encoder spells
some numbers differently (``0.00001`` for ``1e-05``) and writes non-ASCII text as UTF-8, which a
JSON reader reads the same but which would change the bytes.

Decoding: msgspec checks every field's type (an int is no float stamp, a bool no int, ``NaN``
is not JSON), the version first; unknown keys are ignored (additions within version 1, such as
the estimate's ``covariance``, stay readable by older receivers, and payloads without them by
newer ones). Payloads are parsed, never executed; a bad one raises
:class:`~robotstack.errors.InputError` naming the key (``where``) and the field.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from typing import Annotated, Any, Literal, TypeVar

import msgspec
import numpy as np
from numpy.typing import NDArray

from robotstack.errors import InputError
from robotstack.estimate import ODOM_FRAME, PoseEstimate, Status
from robotstack.geometry import Pose2D

VERSION = 1
#: A stack-clock time in ns: a signed 64-bit integer.
Int64 = Annotated[int, msgspec.Meta(ge=-(2**63), le=2**63 - 1)]
#: A source or frame name: not empty.
Name = Annotated[str, msgspec.Meta(min_length=1)]
#: A 3x3 covariance of (x, y, yaw), row-major (m², m·rad, rad²).
Covariance = Annotated[list[float], msgspec.Meta(min_length=9, max_length=9)]


class Estimate(msgspec.Struct, kw_only=True):
    """A localizer's estimate; the pose fields (m, m, rad) are all ``None`` or all given, and
    ``covariance`` is ``None`` (or absent, as older senders write it) when unknown."""

    v: int = VERSION
    stamp_ns: Int64
    source: Name
    frame: Name
    status: Status
    x: float | None = None
    y: float | None = None
    yaw: float | None = None
    covariance: Covariance | None = None
    quality: float | None = None
    error: str | None = None


class MapToOdom(msgspec.Struct, kw_only=True):
    """The selector's map→odom correction (REP-105): ``frame`` → ``child_frame`` is the pose
    ``x``, ``y`` (m), ``yaw`` (rad), valid from the selector step stamped ``stamp_ns``."""

    v: int = VERSION
    stamp_ns: Int64
    frame: Name
    child_frame: Name = ODOM_FRAME
    x: float
    y: float
    yaw: float

    @property
    def pose(self) -> Pose2D:
        """``frame``→``child_frame`` as a pose."""
        return Pose2D(self.x, self.y, self.yaw)


class Setpoint(msgspec.Struct, kw_only=True):
    """A velocity setpoint; its fields keep their version-1 names ``v_mps`` (m/s) and
    ``omega_radps`` (rad/s)."""

    stamp_ns: Int64
    v_mps: float
    omega_radps: float


class Diagnostic(msgspec.Struct, kw_only=True):
    """A state change (``info``) or a fault."""

    stamp_ns: Int64
    level: Literal["info", "fault"]
    text: str


class _Version(msgspec.Struct):
    v: Any = None


_S = TypeVar("_S", bound=msgspec.Struct)
_PATH = re.compile(r" - at `\$(?P<path>[^`]*)`$")
_MISSING = re.compile(r"missing required field `(?P<name>[^`]+)`")
_FIELD = re.compile(r"^\.(?P<name>[A-Za-z_][A-Za-z0-9_]*)")


def encode_json(payload: Mapping[str, Any]) -> bytes:
    """A JSON object payload in version 1's spelling (NaN and infinities are not JSON: they
    become null), for the payloads whose fields are the runtime's records."""

    def clean(value: object) -> object:
        if isinstance(value, float) and not math.isfinite(value):
            return None
        if isinstance(value, Mapping):
            return {str(k): clean(v) for k, v in value.items()}
        if isinstance(value, list | tuple):
            return [clean(v) for v in value]
        return value

    return json.dumps(clean(payload), separators=(",", ":")).encode()


def encode(payload: msgspec.Struct) -> bytes:
    """A struct's payload bytes (see the module docstring)."""
    return encode_json(msgspec.to_builtins(payload))


def _invalid(exc: msgspec.ValidationError, where: str) -> InputError:
    """msgspec's message (``Expected `int`, got `str` - at `$.stamp_ns```) as an error naming
    the key and the top-level field (a deeper path stays in the message)."""
    text, field = str(exc), None
    path = _PATH.search(text)
    if path is not None:
        text = text[: path.start()]
        name = _FIELD.match(path["path"])
        if name is not None:
            field = name["name"]
            if path["path"] != name.group(0):
                text += f" (at {path['path'][1:]})"
    elif (missing := _MISSING.search(text)) is not None:
        field = missing["name"]
    else:
        text = f"payload must be a JSON object: {text}"
    return InputError(text, source=where, field=field)


def decode(data: bytes, kind: type[_S], *, where: str, versioned: bool = True) -> _S:
    """Parse and check a payload of struct ``kind``; ``versioned``: its ``v`` must be
    :data:`VERSION` (checked before the other fields)."""
    try:
        if versioned:
            version = msgspec.json.decode(data, type=_Version).v
            if version != VERSION:
                raise InputError(
                    f"unsupported payload version {version!r}", source=where, field="v"
                )
        return msgspec.json.decode(data, type=kind)
    except msgspec.ValidationError as exc:
        raise _invalid(exc, where) from None
    except msgspec.DecodeError as exc:
        raise InputError(f"payload is not JSON: {exc}", source=where) from None
    except UnicodeDecodeError as exc:  # msgspec's error for a string that is not UTF-8
        raise InputError(f"payload is not JSON: not UTF-8: {exc}", source=where) from None


def encode_estimate(estimate: PoseEstimate) -> bytes:
    """An estimate's payload."""
    pose = estimate.pose
    covariance = estimate.covariance
    return encode(
        Estimate(
            stamp_ns=estimate.stamp_ns,
            source=estimate.source,
            frame=estimate.frame,
            status=estimate.status,
            x=pose.x if pose else None,
            y=pose.y if pose else None,
            yaw=pose.yaw if pose else None,
            covariance=None if covariance is None else covariance.reshape(9).tolist(),
            quality=estimate.quality,
            error=estimate.error,
        )
    )


def decode_estimate(data: bytes, *, where: str) -> PoseEstimate:
    """Parse an estimate payload (stamp left in the sender's clock domain)."""
    payload = decode(data, Estimate, where=where)
    numbers = (payload.x, payload.y, payload.yaw)
    pose = None
    if all(n is not None for n in numbers):
        pose = Pose2D(*(float(n) for n in numbers if n is not None))
    elif any(n is not None for n in numbers):
        raise InputError("x, y and yaw must be given together", source=where, field="x")
    try:
        return PoseEstimate(
            stamp_ns=payload.stamp_ns,
            source=payload.source,
            frame=payload.frame,
            status=payload.status,
            pose=pose,
            covariance=_covariance(payload.covariance, where),
            quality=payload.quality,
            error=payload.error,
        )
    except InputError as exc:  # e.g. status ok without a pose
        raise InputError(exc.message, source=where, field=exc.field or "status") from None


def _covariance(values: list[float] | None, where: str) -> NDArray[np.float64] | None:
    """The 3x3 matrix of a payload's ``covariance`` (symmetric within rounding) or None."""
    if values is None:
        return None
    matrix = np.array(values, dtype=np.float64).reshape(3, 3)
    if not np.allclose(matrix, matrix.T, rtol=1e-9, atol=1e-12):
        raise InputError("must be symmetric", source=where, field="covariance")
    return matrix


def encode_map_to_odom(stamp_ns: int, map_frame: str, pose: Pose2D) -> bytes:
    """The map→odom payload of a correction valid from ``stamp_ns`` (stack clock)."""
    return encode(MapToOdom(stamp_ns=stamp_ns, frame=map_frame, x=pose.x, y=pose.y, yaw=pose.yaw))


def decode_map_to_odom(data: bytes, *, where: str) -> MapToOdom:
    """Parse a map→odom payload."""
    return decode(data, MapToOdom, where=where)


def decode_setpoint(data: bytes, *, where: str) -> tuple[int, float, float]:
    """``(stamp_ns, v, omega)`` (m/s, rad/s) of a setpoint payload."""
    payload = decode(data, Setpoint, where=where, versioned=False)
    return payload.stamp_ns, payload.v_mps, payload.omega_radps


def encode_diagnostic(stamp_ns: int, text: str, *, fault: bool) -> bytes:
    """A diagnostics payload."""
    return encode(Diagnostic(stamp_ns=stamp_ns, level="fault" if fault else "info", text=text))
