"""World files: parsing, errors that name the file and key, routes."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from robotstack.errors import InputError
from robotstack.sim.routes import Route
from robotstack.sim.world import World, load_world, parse_world, world_names

Room = Callable[..., World]


def test_builtin_office_world(office: World) -> None:
    assert "office" in world_names()
    assert office.size_m == (24.0, 12.0)
    assert [c.id for c in office.conditions] == [1, 2, 3, 4]
    assert {(c.time_of_day, c.blinds) for c in office.conditions} == {
        ("midday", "open"),
        ("midday", "closed"),
        ("night", "open"),
        ("night", "closed"),
    }
    assert 45.0 < office.route("loop").length_m < 55.0
    assert office.route("quick").length_m < office.route("loop").length_m
    assert office.condition("night-closed").id == 4


def test_surface_normals_face_into_the_room(office: World) -> None:
    centre = np.array([12.0, 6.0, 1.5])
    room = {"floor", "ceiling", "west_wall", "north_wall", "east_wall", "south_wall"}
    for surface in office.surfaces:
        if surface.name not in room and surface.slot != "window":
            continue  # furniture faces outwards, away from its own centre
        towards = centre - surface.corners().mean(axis=0)
        assert float(surface.normal @ towards) > 0, surface.name


def _room_data() -> dict[str, Any]:
    return {
        "name": "t",
        "room": {"size_m": [4.0, 4.0]},
        "wall": [{"name": "w", "from": [0, 0], "to": [0, 4], "texture": "posters"}],
        "condition": [{"id": 1, "name": "c"}],
    }


def _many_fine_walls(data: dict[str, Any]) -> None:
    """Six 20 m walls at 1000 px/m: each texture fits, all of them together do not."""
    data["room"].update(size_m=[20.0, 20.0])
    data["textures"] = {"wall_px_per_m": 1000.0}
    data["wall"] = [
        {"name": f"w{i}", "from": [0, i], "to": [20, i], "texture": "posters"} for i in range(6)
    ]


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (lambda d: d.update(colour="red"), "colour"),
        (lambda d: d["room"].update(size_m=[4.0]), "room.size_m"),
        (lambda d: d["room"].update(size_m=[4.0, math.inf]), "room.size_m"),
        (lambda d: d["wall"][0].update(to=[0, True]), "wall[0].to"),
        (lambda d: d["wall"][0].update(texture="marble"), "texture"),
        (lambda d: d["wall"][0].update(slot="window"), "texture"),
        (
            lambda d: d["wall"].append(
                {"name": "g", "from": [1, 1], "to": [2, 1], "slot": "glass"}
            ),
            "condition[0].slots",
        ),
        (lambda d: d["condition"][0].update(sun_pattern="zigzag"), "condition[0].sun_pattern"),
        (lambda d: d["wall"][0].update(present_in=[]), "present_in"),
        (lambda d: d["wall"][0].update(present_in=["night"]), "present_in"),
        (lambda d: d["wall"][0].update(present_in=[2]), "surface w.present_in"),
        (lambda d: d["condition"].append({"id": 1, "name": "again"}), "condition.id"),
        (lambda d: d.update(condition=[]), "condition"),
        (lambda d: d.update(route=[{"name": "r", "points": [[0, 0], [1, 0]]}]), "points"),
        (
            lambda d: d.update(
                route=[{"name": "r", "points": [[0, 0], [1, 0], [1, 1]], "corner_radius_m": 5.0}]
            ),
            "corner_radius_m",
        ),
        # textures the renderer could not hold (a 1e5 m room is 8e13 texels at 90 px/m)
        (lambda d: d["room"].update(size_m=[1e5, 1e5]), "surface floor"),
        (_many_fine_walls, "textures"),
        # ends whose difference overflows a float (was numpy's overflow RuntimeWarning)
        (lambda d: d["wall"][0].update({"from": [1e308, 0], "to": [-1e308, 0]}), "wall[0].to"),
        (lambda d: d["wall"][0].update({"from": [1e200, 0], "to": [-1e200, 0]}), "surface w"),
    ],
)
@pytest.mark.filterwarnings("error::RuntimeWarning")
def test_bad_world_data_names_the_key(change: Callable[[dict[str, Any]], None], field: str) -> None:
    data = _room_data()
    change(data)
    with pytest.raises(InputError) as error:
        parse_world(data, source="bad.toml")
    assert "bad.toml" in str(error.value)
    assert field in str(error.value)


def test_load_world_reports_missing_and_broken_files(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="unknown world 'moon'"):
        load_world("moon")
    broken = tmp_path / "broken.toml"
    broken.write_text("name = \n", encoding="utf-8")
    with pytest.raises(InputError, match=r"broken\.toml"):
        load_world(str(broken))


def test_a_new_world_is_a_data_file(tmp_path: Path) -> None:
    path = tmp_path / "hall.toml"
    path.write_text(
        """
name = "hall"
[room]
size_m = [6.0, 4.0]
[[wall]]
name = "w"
from = [0.0, 0.0]
to = [0.0, 4.0]
texture = "posters"
[[route]]
name = "r"
points = [[1.0, 1.0], [5.0, 1.0], [5.0, 3.0], [1.0, 3.0]]
corner_radius_m = 0.5
[[condition]]
id = 1
name = "only"
""",
        encoding="utf-8",
    )
    world = load_world(str(path))
    assert world.name == "hall"
    assert world.route("r").length_m == pytest.approx(12.0 - 4 * (2 - math.pi / 2) * 0.5)


def test_closed_route_is_smooth_and_returns_to_its_start() -> None:
    route = Route("sq", [(0, 0), (10, 0), (10, 5), (0, 5)], closed=True, corner_radius_m=1.0)
    assert route.length_m == pytest.approx(30.0 - 4 * (2 - math.pi / 2))
    start, end = route.pose_at(0.0), route.pose_at(route.length_m - 1e-9)
    assert start.distance_to(end) < 1e-6
    poses = route.sample(0.05)
    steps = np.hypot(*np.diff(poses[:, :2], axis=0).T)
    assert np.allclose(steps, steps[0], rtol=1e-3)  # uniform in arc length: no jumps
    dyaw = np.abs(np.angle(np.exp(1j * np.diff(poses[:, 2]))))
    assert dyaw.max() < 0.05 / 1.0 + 1e-6  # heading changes at most ds / radius
    # Heading points along the path.
    headings = np.arctan2(np.diff(poses[:, 1]), np.diff(poses[:, 0]))
    mid = np.angle(np.exp(1j * poses[:-1, 2]) + np.exp(1j * poses[1:, 2]))  # circular mean
    assert np.abs(np.angle(np.exp(1j * (headings - mid)))).max() < 1e-2
    assert route.max_curvature_per_m == pytest.approx(1.0)


def test_open_route_clamps_at_its_ends() -> None:
    route = Route("line", [(0, 0), (3, 0), (3, 3)], closed=False, corner_radius_m=1.0)
    assert route.pose_at(-5.0).distance_to(route.pose_at(0.0)) == 0
    end = route.pose_at(route.length_m + 10.0)
    assert (end.x, end.y) == pytest.approx((3.0, 3.0))
    assert end.yaw == pytest.approx(math.pi / 2)


def test_a_pattern_is_one_texture_in_two_places_and_present_in_moves_it() -> None:
    data = _room_data()
    data["condition"].append({"id": 2, "name": "night"})
    screen = {"texture": "posters", "pattern": "screen"}  # one object in two places
    data["wall"] += [
        {"name": "a", "from": [1, 1], "to": [1, 3], **screen, "present_in": [1]},
        {"name": "b", "from": [3, 1], "to": [3, 3], **screen, "present_in": [2]},
        {"name": "c", "from": [2, 1], "to": [2, 3], "texture": "posters"},
    ]
    world = parse_world(data, source="t.toml")
    index = {s.name: i for i, s in enumerate(world.surfaces)}
    a, b, c = (world.albedo(index[n], "posters") for n in "abc")
    assert np.array_equal(a, b)  # the same print
    assert a.shape == c.shape and not np.array_equal(a, c)  # another surface, another print
    day, night = world.condition(1), world.condition(2)
    assert [world.surfaces[index[n]].present(day) for n in "abc"] == [True, False, True]
    assert [world.surfaces[index[n]].present(night) for n in "abc"] == [False, True, True]
