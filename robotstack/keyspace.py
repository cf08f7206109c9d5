"""The distributed key space, version 1: key names, for Eclipse Zenoh or any other transport.

Keys live under ``robotstack/@v1/<robot>/`` (:func:`key`); the version segment changes when a
payload changes incompatibly. The payloads, their schemas and codec are
:mod:`robotstack.payloads.v1` (a room of its own: it is built on msgspec, which core may not
import). Every payload is published with the Zenoh encoding :data:`ENCODING`
(``application/json``).
"""

from __future__ import annotations

import re

from robotstack.errors import InputError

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
