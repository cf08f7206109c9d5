"""Shared fixtures of the simulator tests: the built-in world loads (and bakes) once per session."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import cv2
import pytest

from robotstack.sim.renderer import StereoRenderer
from robotstack.sim.world import World, load_world, parse_world

cv2.setNumThreads(1)


@pytest.fixture(scope="session")
def office() -> World:
    return load_world("office")


@pytest.fixture(scope="session")
def office_renderer(office: World) -> StereoRenderer:
    return StereoRenderer(office, resolution="VGA", seed=3)


def _plain_room(extra_walls: list[dict[str, Any]] | None = None, **overrides: Any) -> World:
    """A 10 m x 10 m x 3 m room painted light grey, with optional extra walls (markers)."""
    data: dict[str, Any] = {
        "name": "plain",
        "seed": 1,
        "room": {
            "size_m": [10.0, 10.0],
            "height_m": 3.0,
            "floor_texture": "paint_light",
            "ceiling_texture": "paint_light",
        },
        "wall": [
            {"name": "west", "from": [0.0, 0.0], "to": [0.0, 10.0], "texture": "paint_light"},
            {"name": "north", "from": [0.0, 10.0], "to": [10.0, 10.0], "texture": "paint_light"},
            {"name": "east", "from": [10.0, 10.0], "to": [10.0, 0.0], "texture": "paint_light"},
            {"name": "south", "from": [10.0, 0.0], "to": [0.0, 0.0], "texture": "paint_light"},
            *(extra_walls or []),
        ],
        "lighting": {"ambient": 1.0},
        "route": [{"name": "square", "points": [[2, 2], [8, 2], [8, 8], [2, 8]]}],
        "condition": [{"id": 1, "name": "flat", "noise_sigma": 0.0}],
    }
    data.update(overrides)
    return parse_world(data, source="<plain room>")


@pytest.fixture
def plain_room() -> Callable[..., World]:
    """Factory of plain rooms: ``plain_room([marker_wall, ...])``."""
    return _plain_room
