"""Demo settings, route cutting, map cache keys and recording names (fast, no rendering)."""

from __future__ import annotations

from pathlib import Path

import pytest

from robotstack.errors import InputError
from robotstack.runtime.demo.maps import cache_key, map_stations_m
from robotstack.runtime.demo.runner import record_paths
from robotstack.runtime.demo.settings import CHANGED_REGION_MIN_Y_M, full, quick
from robotstack.sim.world import load_world


def test_quick_route_runs_from_the_aisle_into_the_changed_region() -> None:
    route = quick().route(load_world("office"))
    assert 13.0 < route.length_m < 15.0
    assert route.pose_at(0.0).y < CHANGED_REGION_MIN_Y_M
    assert route.pose_at(route.length_m).y > CHANGED_REGION_MIN_Y_M
    assert full().route(load_world("office")).length_m > 45.0


def test_cut_route_starts_where_asked_and_has_the_length() -> None:
    settings = quick().replace(start_m=4.5, limit_m=5.0)
    world = load_world("office")
    base, cut = quick().route(world), settings.route(world)
    assert cut.pose_at(0.0).distance_to(base.pose_at(4.5)) < 1e-6
    assert abs(cut.length_m - 5.0) < 0.01
    assert cut.pose_at(cut.length_m).distance_to(base.pose_at(9.5)) < 0.01


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"mapper": "magic"}, "mapper"),
        ({"drives": (5,)}, "drives"),
        ({"conditions": ()}, "conditions"),
        ({"camera_hz": 0.0}, "camera_hz"),
        ({"limit_m": 0.5}, "limit_m"),
        ({"start_m": -1.0}, "start_m"),
    ],
)
def test_bad_settings_name_the_field(changes: dict[str, object], field: str) -> None:
    with pytest.raises(InputError) as caught:
        quick().replace(**changes)
    assert caught.value.field == field


def test_cache_key_is_stable_and_covers_what_the_map_depends_on() -> None:
    settings = quick()
    key = cache_key(settings, 1)
    assert key == cache_key(quick(), 1)
    assert key != cache_key(settings, 2)
    assert key != cache_key(settings.replace(resolution="HD720"), 1)
    assert key != cache_key(settings.replace(mapper="posed"), 1)
    assert key != cache_key(settings.replace(map_seed=1), 1)
    assert key != cache_key(settings.replace(route_name="loop"), 1)
    # the running conditions and the drive settings do not change the maps
    assert key == cache_key(settings.replace(drives=(3,), camera_hz=4.0, window=20), 1)


def test_map_stations_do_not_repeat_the_start_of_a_closed_route() -> None:
    closed = map_stations_m(10.0, 0.3, closed=True)
    assert closed[0] == 0.0 and closed[-1] < 10.0
    open_ = map_stations_m(10.0, 0.3, closed=False)
    assert open_[-1] == 10.0
    assert max(abs(d - 0.3) for d in (closed[1] - closed[0], open_[1] - open_[0])) < 0.05


def test_record_names_one_file_per_condition() -> None:
    assert record_paths(None, (1, 2, 3, 4)) == {}
    assert record_paths(Path("r/run.mcap"), (3,)) == {3: Path("r/run.mcap")}
    assert record_paths(Path("r/run.mcap"), (1, 3))[3] == Path("r/run-cond3.mcap")
