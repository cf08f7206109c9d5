"""The distributed key space and payloads (version 1), for Eclipse Zenoh or any other transport.

Keys live under ``robotstack/@v1/<robot>/``:

=========================================  =====================================================
key                                        payload (UTF-8 JSON object)
=========================================  =====================================================
``localizer/<name>/pose``                  an estimate (see :func:`encode_estimate`)
``odometry``                               the wheel-odometry estimate (frame ``odom``)
``selection``                              ``{stamp_ns, status, selected, valid: [...], v: {}}``
``status``                                 ``{stamp_ns, state, faults: [...], speeds: {...}}``
``diagnostics``                            ``{stamp_ns, level: "info"|"fault", text}``
``cmd/setpoint``                           ``{stamp_ns, v_mps, omega_radps}`` (accepted)
``remote/<name>/pose``                     an estimate from a remote localizer (accepted)
=========================================  =====================================================

An estimate is ``{"v": 1, "stamp_ns": int, "source": str, "frame": str, "status": "ok"|"lost"|
"initializing", "x": m, "y": m, "yaw": rad, "covariance": [9 numbers]|null, "quality": float|null,
"error": str|null}`` with the pose fields ``null`` when absent; ``covariance`` is the 3x3
covariance of (x, y, yaw) row-major (m², m·rad, rad²), ``null`` or absent when unknown (an
addition to version 1: older payloads without it still parse). ``stamp_ns`` is in the SENDER's
clock domain: a receiver maps it into its own stack clock at its boundary
(:class:`robotstack.clock.StampMapper`). Payloads are parsed, never executed; bad ones raise
:class:`InputError` naming the key and field. Every payload is published with the Zenoh encoding
:data:`ENCODING` (``application/json``).

The codec is written out by hand (``_field``) rather than with a schema library: this module is
core, which imports only the standard library, numpy, scipy and pluggy (design notes, "Rooms"),
and neither msgspec nor pydantic is a dependency of the project.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from robotstack.errors import InputError
from robotstack.estimate import PoseEstimate, Status
from robotstack.geometry import Pose2D
from robotstack.ranges import FINITE

PAYLOAD_VERSION = 1
KEY_ROOT = "robotstack/@v1"
#: The Zenoh encoding (a MIME type) of every payload in this key space.
ENCODING = "application/json"
_SEGMENT = re.compile(r"^[A-Za-z0-9_.-]+$")


def key(robot: str, *parts: str) -> str:
    """A key under the robot's root; every segment must be a plain name (no ``*``, ``/``)."""
    for segment in (robot, *parts):
        if not _SEGMENT.match(segment):
            raise InputError(f"key segment {segment!r} must match {_SEGMENT.pattern}")
    return "/".join((KEY_ROOT, robot, *parts))


def encode_json(payload: Mapping[str, Any]) -> bytes:
    """A JSON payload (NaN and infinities are not JSON: they become null)."""

    def clean(value: object) -> object:
        if isinstance(value, float) and not math.isfinite(value):
            return None
        if isinstance(value, Mapping):
            return {str(k): clean(v) for k, v in value.items()}
        if isinstance(value, list | tuple):
            return [clean(v) for v in value]
        return value

    return json.dumps(clean(payload), separators=(",", ":")).encode()


def decode_json(data: bytes, *, where: str) -> dict[str, Any]:
    """Parse a JSON object payload; errors name ``where`` (the key)."""
    try:
        value = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"payload is not JSON: {exc}", source=where) from exc
    if not isinstance(value, dict):
        raise InputError("payload must be a JSON object", source=where)
    return value


def encode_estimate(estimate: PoseEstimate) -> bytes:
    """An estimate as a version-1 payload."""
    pose = estimate.pose
    return encode_json(
        {
            "v": PAYLOAD_VERSION,
            "stamp_ns": estimate.stamp_ns,
            "source": estimate.source,
            "frame": estimate.frame,
            "status": estimate.status.value,
            "x": pose.x if pose else None,
            "y": pose.y if pose else None,
            "yaw": pose.yaw if pose else None,
            "covariance": (
                None if estimate.covariance is None else estimate.covariance.reshape(9).tolist()
            ),
            "quality": estimate.quality,
            "error": estimate.error,
        }
    )


def _field(
    payload: Mapping[str, Any],
    name: str,
    kind: type | tuple[type, ...],
    where: str,
    *,
    optional: bool = False,
) -> Any:
    value = payload.get(name)
    if value is None and optional:
        return None
    if (isinstance(value, bool) and kind is not bool) or not isinstance(value, kind):
        raise InputError(f"must be {kind}, got {value!r}", source=where, field=name)
    return value


def decode_estimate(data: bytes, *, where: str) -> PoseEstimate:
    """Parse a version-1 estimate payload (stamp left in the sender's clock domain)."""
    payload = decode_json(data, where=where)
    if payload.get("v") != PAYLOAD_VERSION:
        raise InputError(
            f"unsupported payload version {payload.get('v')!r}", source=where, field="v"
        )
    stamp = _field(payload, "stamp_ns", int, where)
    try:
        status = Status(_field(payload, "status", str, where))
    except ValueError:
        raise InputError(
            f"unknown status {payload.get('status')!r}", source=where, field="status"
        ) from None
    numbers = [_field(payload, n, (int, float), where, optional=True) for n in ("x", "y", "yaw")]
    pose = None
    if all(n is not None for n in numbers):
        pose = Pose2D(*(float(n) for n in numbers))
    elif any(n is not None for n in numbers):
        raise InputError("x, y and yaw must be given together", source=where, field="x")
    quality = _field(payload, "quality", (int, float), where, optional=True)
    return PoseEstimate(
        stamp_ns=stamp,
        source=_field(payload, "source", str, where),
        frame=_field(payload, "frame", str, where),
        status=status,
        pose=pose,
        covariance=_covariance(payload, where),
        quality=None if quality is None else float(quality),
        error=_field(payload, "error", str, where, optional=True),
    )


def _covariance(payload: Mapping[str, Any], where: str) -> NDArray[np.float64] | None:
    """The 3x3 covariance of a payload's ``covariance`` (9 finite numbers, row-major, symmetric
    within rounding) or None."""
    values = _field(payload, "covariance", list, where, optional=True)
    if values is None:
        return None
    if len(values) != 9 or any(map(FINITE.problem, values)):
        raise InputError(
            "must be 9 finite numbers (3x3, row-major)", source=where, field="covariance"
        )
    matrix = np.array(values, dtype=np.float64).reshape(3, 3)
    if not np.allclose(matrix, matrix.T, rtol=1e-9, atol=1e-12):
        raise InputError("must be symmetric", source=where, field="covariance")
    return matrix


def decode_setpoint(data: bytes, *, where: str) -> tuple[int, float, float]:
    """``(stamp_ns, v, omega)`` (m/s, rad/s) of a setpoint payload, whose fields keep their
    version-1 names ``v_mps`` and ``omega_radps``; values must be finite."""
    payload = decode_json(data, where=where)
    stamp = _field(payload, "stamp_ns", int, where)
    v = float(_field(payload, "v_mps", (int, float), where))
    omega = float(_field(payload, "omega_radps", (int, float), where))
    if not (math.isfinite(v) and math.isfinite(omega)):
        raise InputError("setpoint must be finite", source=where, field="v_mps")
    return stamp, v, omega
