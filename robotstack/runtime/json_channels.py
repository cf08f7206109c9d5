"""JSON Schemas (draft 2020-12) of the recorder's JSON channels, one per channel, so a viewer
(Foxglove's plots and raw message panels) and any MCAP reader know each field's type and unit.

Every payload starts with ``stamp_ns``: the data's own stamp on the stack clock (ns; the
recording's metadata ``time`` record gives the offset to the file's log times). A value that is
not finite (a ``v`` of NaN) is written as ``null``, so numbers are ``["number", "null"]``.
"""

from __future__ import annotations

from typing import Any

from robotstack.drivers.zed2.imu_csv import COLUMNS as IMU_COLUMNS
from robotstack.estimate import Status
from robotstack.selection.trace import SelectionStatus

_NUMBER = {"type": ["number", "null"]}
_STAMP = {"type": "integer", "description": "the data's stamp on the stack clock (ns)"}


def _object(title: str, properties: dict[str, Any], required: list[str]) -> dict[str, Any]:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "type": "object",
        "properties": {"stamp_ns": _STAMP, **properties},
        "required": ["stamp_ns", *required],
    }


#: ``/localizer/<name>/status``: one localizer estimate of any status.
LOCALIZER_STATUS = _object(
    "robotstack.LocalizerStatus",
    {
        "status": {"type": "string", "enum": [s.value for s in Status]},
        "frame": {"type": "string", "description": "the estimate's frame (map, odom, ...)"},
        "quality": {**_NUMBER, "description": "the localizer's quality figure (unitless)"},
        "error": {"type": ["string", "null"], "description": "why it is not OK"},
    },
    ["status", "frame"],
)

#: ``/selection``: one step of the map selector.
SELECTION = _object(
    "robotstack.Selection",
    {
        "status": {"type": "string", "enum": [s.value for s in SelectionStatus]},
        "selected": {"type": ["string", "null"], "description": "the selected map"},
        "valid": {"type": "array", "items": {"type": "string"}, "description": "valid set"},
        "v": {
            "type": "object",
            "additionalProperties": _NUMBER,
            "description": "relative pose difference v per map (m)",
        },
        "frame_sequence": {"type": "integer"},
        "frame_stamp_ns": {"type": "integer", "description": "the frame, stack clock (ns)"},
        "frame_original_stamp_ns": {
            "type": "integer",
            "description": "the frame in the source's own clock domain (ns)",
        },
        "feedback_stamp_ns": {
            "type": "integer",
            "description": "the newest wheel feedback, stack clock (ns)",
        },
        "feedback_original_stamp_ns": {
            "type": ["integer", "null"],
            "description": "the newest wheel feedback in the interface's clock domain (ns)",
        },
    },
    ["status", "selected"],
)

#: ``/cmd/commanded`` and ``/cmd/smoothed``: a velocity command.
COMMAND = _object(
    "robotstack.VelocityCommand",
    {
        "v_m_s": {**_NUMBER, "description": "forward speed (m/s)"},
        "omega_rad_s": {**_NUMBER, "description": "yaw rate, counter-clockwise (rad/s)"},
    },
    ["v_m_s", "omega_rad_s"],
)

#: ``/can/frames``: one raw CAN frame, received or sent.
CAN_FRAME = _object(
    "robotstack.CanFrame",
    {
        "id": {"type": "integer", "description": "arbitration id"},
        "dlc": {"type": "integer", "minimum": 0, "maximum": 64},
        "data": {"type": "string", "description": "payload bytes, hex"},
        "extended": {"type": "boolean"},
        "error_frame": {"type": "boolean"},
        "direction": {"type": "string", "enum": ["rx", "tx"]},
        "original_stamp_ns": {
            "type": ["integer", "null"],
            "description": "the interface's own stamp (SocketCAN: kernel wall clock, ns)",
        },
    },
    ["id", "dlc", "data", "extended", "error_frame", "direction"],
)

#: ``/imu``: one IMU sample or ZED2 sensor report (the columns of ``zed2 imu --record``'s CSV;
#: the runtime's samples carry the stamps, gyro, accelerometer and IMU temperature only).
_IMU_INTEGERS = {
    "device_time_ns": "the sample in the IMU's own clock (ns)",
    "frame_sync": "1: taken at a video frame",
    "frame_sync_count": "the MCU's video frame count",
    "moving": "1: the MCU flags motion",
    "falling": "1: the MCU flags free fall",
}
_IMU_UNITS = {
    "_rad_s": "rad/s, IMU frame",
    "_m_s2": "m/s^2 (specific force), IMU frame",
    "_c": "degC",
    "_t": "tesla",
    "_pa": "Pa",
    "_percent": "% relative humidity",
}


def _imu_property(name: str) -> dict[str, Any]:
    if name in _IMU_INTEGERS:
        return {"type": ["integer", "null"], "description": _IMU_INTEGERS[name]}
    unit = next(u for suffix, u in _IMU_UNITS.items() if name.endswith(suffix))
    return {**_NUMBER, "description": unit}


IMU = _object(
    "robotstack.ImuSample",
    {name: _imu_property(name) for name in IMU_COLUMNS if name != "stamp_ns"},
    [n for n in IMU_COLUMNS if n.startswith(("gyro_", "accel_"))],
)
