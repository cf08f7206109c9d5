"""The marker map file: where each fiducial marker hangs in the map frame.

TOML, parsed never executed::

    version = 1
    dictionary = "DICT_4X4_50"     # an OpenCV predefined ArUco dictionary

    [[marker]]
    id = 3
    size_m = 0.30                  # black square's side length (m)
    x = 4.0                        # marker centre in the map frame (m)
    y = 2.5
    z = 1.2
    yaw = 3.14159                  # direction the marker's face looks, about +z (rad)

Markers hang vertically. In the marker frame (OpenCV's convention) x runs to the right as seen by
a viewer facing the marker, y up, z out of the face toward the viewer.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from robotstack.errors import InputError
from robotstack.ranges import FINITE, POSITIVE, Range, check_value

FORMAT_VERSION = 1


@dataclass(frozen=True)
class Marker:
    """One marker: id, side length (m) and its pose ``T_map_marker`` (4x4)."""

    marker_id: int
    size_m: float
    T_map_marker: NDArray[np.float64]

    def corners_map(self) -> NDArray[np.float64]:
        """(4, 3) corners in the map frame, in ArUco's order (top-left, top-right,
        bottom-right, bottom-left as seen facing the marker)."""
        h = self.size_m / 2.0
        local = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
        return local @ self.T_map_marker[:3, :3].T + self.T_map_marker[:3, 3]


def marker_pose(x: float, y: float, z: float, yaw: float) -> NDArray[np.float64]:
    """``T_map_marker`` of a vertical marker centred at (x, y, z) whose face looks along yaw."""
    c, s = math.cos(yaw), math.sin(yaw)
    pose = np.eye(4)
    pose[:3, 0] = (-s, c, 0.0)
    pose[:3, 1] = (0.0, 0.0, 1.0)
    pose[:3, 2] = (c, s, 0.0)
    pose[:3, 3] = (x, y, z)
    return pose


@dataclass(frozen=True)
class MarkerMap:
    """All markers of a map and the dictionary they come from."""

    dictionary: str
    markers: dict[int, Marker]

    def aruco_dictionary(self) -> cv2.aruco.Dictionary:
        """The OpenCV dictionary object."""
        return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))


def _number(table: dict[str, Any], key: str, where: str, *, positive: bool = False) -> float:
    value: Any = table.get(key)
    check_value(value, POSITIVE if positive else FINITE, key, source=where, error=InputError)
    return float(value)


def load_marker_map(path: str | Path) -> MarkerMap:
    """Read a marker map file; errors name the file, the marker entry and the key."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(f"cannot read marker map: {exc.strerror}", source=str(path)) from exc
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"not valid TOML: {exc}", source=str(path)) from exc
    if data.get("version") != FORMAT_VERSION:
        raise InputError(
            f"unsupported version {data.get('version')!r} (this reader knows {FORMAT_VERSION})",
            source=str(path),
            field="version",
        )
    dictionary = data.get("dictionary", "DICT_4X4_50")
    if (
        not isinstance(dictionary, str)
        or not dictionary.startswith("DICT_")
        or not hasattr(cv2.aruco, dictionary)
    ):
        raise InputError(
            f"unknown ArUco dictionary {dictionary!r}", source=str(path), field="dictionary"
        )
    entries = data.get("marker", [])
    if not isinstance(entries, list) or not entries:
        raise InputError("needs at least one [[marker]] table", source=str(path), field="marker")
    markers: dict[int, Marker] = {}
    for index, entry in enumerate(entries):
        where = f"{path}: marker[{index}]"
        if not isinstance(entry, dict):
            raise InputError("must be a table", source=where)
        marker_id: Any = entry.get("id")
        check_value(marker_id, Range(0, integer=True), "id", source=where, error=InputError)
        if marker_id in markers:
            raise InputError(f"marker id {marker_id} appears twice", source=where, field="id")
        pose = marker_pose(*(_number(entry, k, where) for k in ("x", "y", "z", "yaw")))
        markers[marker_id] = Marker(marker_id, _number(entry, "size_m", where, positive=True), pose)
    return MarkerMap(dictionary, markers)
