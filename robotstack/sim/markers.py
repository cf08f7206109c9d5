"""Fiducial markers in the simulated world: ArUco markers as textured planes.

A :class:`MarkerPlacement` hangs one vertical marker (``cv2.aruco.generateImageMarker``) with a
white quiet zone around it; :func:`with_markers` returns a copy of a world with the marker
planes added (:meth:`World.with_surfaces`), and :func:`marker_map_text` writes the same
placements as a marker map file for a fiducial localizer (the format of the ``robotstack-aruco``
plugin: ``version = 1``, ``dictionary``, one ``[[marker]]`` per marker with ``id``, ``size_m``
and the centre ``x``, ``y``, ``z`` and facing ``yaw``, map = world frame).

A marker's face looks along ``yaw`` (about +z); seen by a viewer facing it, its texture's
columns run to the viewer's right and its rows down.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from robotstack.errors import InputError
from robotstack.sim.world import Surface, World

#: Texels per marker bit cell in the generated texture.
TEXELS_PER_CELL = 16
#: Width of the white quiet zone around the black square, in marker bit cells.
QUIET_ZONE_CELLS = 1.0
#: How far (m) a marker plane stands out from whatever it is hung on, along its facing.
STANDOFF_M = 0.01


@dataclass(frozen=True)
class MarkerPlacement:
    """One marker: ``marker_id`` in ``dictionary`` (an OpenCV predefined ArUco dictionary
    name), ``size_m`` the black square's side, centre (``x``, ``y``, ``z``) in the world frame
    (m) and ``yaw`` the direction its face looks (rad)."""

    marker_id: int
    size_m: float
    x: float
    y: float
    z: float
    yaw: float
    dictionary: str = "DICT_4X4_50"


def _dictionary(name: str) -> cv2.aruco.Dictionary:
    if not name.startswith("DICT_") or not hasattr(cv2.aruco, name):
        raise InputError(f"unknown ArUco dictionary {name!r}", field="dictionary")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


def marker_image(placement: MarkerPlacement) -> tuple[NDArray[np.uint8], float]:
    """The marker's albedo texture (black square, white quiet zone, one frame texel on each
    side) and the side (m) of the plane it covers."""
    dictionary = _dictionary(placement.dictionary)
    if not 0 <= placement.marker_id < dictionary.bytesList.shape[0]:
        raise InputError(
            f"marker id {placement.marker_id} is not in {placement.dictionary}", field="marker_id"
        )
    if not placement.size_m > 0:
        raise InputError(f"must be > 0, got {placement.size_m}", field="size_m")
    cells = dictionary.markerSize + 2  # the bits and the black border
    side_px = cells * TEXELS_PER_CELL
    square = cv2.aruco.generateImageMarker(dictionary, placement.marker_id, side_px, borderBits=1)
    quiet_px = round(QUIET_ZONE_CELLS * TEXELS_PER_CELL)
    padded = np.pad(np.asarray(square, np.uint8), quiet_px + 1, constant_values=255)
    plane_m = placement.size_m * (side_px + 2 * quiet_px) / side_px
    return np.asarray(padded, np.uint8), plane_m


def marker_surface(
    placement: MarkerPlacement, texture: str, plane_m: float, px_per_m: float
) -> Surface:
    """The vertical plane (``plane_m`` square) of a marker, facing ``yaw``, textured
    ``texture`` (``px_per_m`` texels per metre), standing :data:`STANDOFF_M` out along its
    facing."""
    c, s = math.cos(placement.yaw), math.sin(placement.yaw)
    facing = np.array([c, s, 0.0])
    right = np.array([-s, c, 0.0])  # the viewer's right when facing the marker
    down = np.array([0.0, 0.0, -1.0])
    centre = np.array([placement.x, placement.y, placement.z]) + STANDOFF_M * facing
    half = plane_m / 2.0
    return Surface(
        name=f"marker_{placement.marker_id}",
        origin=centre - half * right - half * down,
        u=right,
        v=down,
        width_m=plane_m,
        height_m=plane_m,
        texture=texture,
        slot=None,
        px_per_m=px_per_m,
    )


def with_markers(world: World, placements: Sequence[MarkerPlacement]) -> World:
    """A copy of ``world`` with every marker of ``placements`` hung as a textured plane."""
    ids = [p.marker_id for p in placements]
    if len(set(ids)) != len(ids):
        raise InputError(f"marker ids must be unique, got {ids}", field="marker_id")
    surfaces, images = [], {}
    for placement in placements:
        image, plane_m = marker_image(placement)
        texture = f"aruco:{placement.dictionary}:{placement.marker_id}"
        images[texture] = image
        px_per_m = (image.shape[1] - 2) / plane_m
        surfaces.append(marker_surface(placement, texture, plane_m, px_per_m))
    return world.with_surfaces(surfaces, images)


def marker_map_text(placements: Sequence[MarkerPlacement]) -> str:
    """The placements as a marker map file (TOML, version 1; one dictionary for all)."""
    dictionaries = {p.dictionary for p in placements}
    if len(dictionaries) != 1:
        raise InputError(
            f"a marker map holds one dictionary, got {sorted(dictionaries)}", field="dictionary"
        )
    lines = ["version = 1", f'dictionary = "{dictionaries.pop()}"']
    for p in placements:
        lines += [
            "",
            "[[marker]]",
            f"id = {p.marker_id}",
            f"size_m = {p.size_m!r}",
            f"x = {p.x!r}",
            f"y = {p.y!r}",
            f"z = {p.z!r}",
            f"yaw = {p.yaw!r}",
        ]
    return "\n".join(lines) + "\n"
