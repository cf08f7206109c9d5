"""Wheel odometry of the demo's map-construction drive: exact without drive noise, drifting by
about the simulator's 1-2 % with its realistic noise, seeded."""

from __future__ import annotations

import numpy as np

from robotstack.drivers.joyunit import SimNoise
from robotstack.runtime.demo.maps import drive_odometry, map_stations_m
from robotstack.runtime.demo.settings import quick
from robotstack.sim.world import load_world


def _truth():
    settings = quick()
    route = settings.route(load_world(settings.world))
    stations = map_stations_m(route.length_m, settings.map_spacing_m, route.closed)
    return [route.pose_at(float(s)) for s in stations], route.length_m


def _relative_to_start(truth):
    return np.array([[p.relative_to(truth[0]).x, p.relative_to(truth[0]).y] for p in truth])


def test_without_noise_the_odometry_is_the_route() -> None:
    truth, _ = _truth()
    odom = drive_odometry(truth, 600_000_000, noise=SimNoise(), control_period_s=0.02, seed=1)
    assert len(odom) == len(truth)
    np.testing.assert_array_equal(odom.stamps_ns, np.arange(len(truth)) * 600_000_000)
    # exact on straights and arcs; where a straight runs into an arc between two frames the
    # chair's arc through both poses differs by millimetres
    np.testing.assert_allclose(odom.positions()[:, :2], _relative_to_start(truth), atol=0.01)


def test_realistic_noise_drifts_like_the_simulated_drive_and_is_seeded() -> None:
    truth, length = _truth()
    noise = SimNoise.realistic()
    odom = drive_odometry(truth, 600_000_000, noise=noise, control_period_s=0.02, seed=1)
    drift = np.hypot(*(odom.positions()[:, :2] - _relative_to_start(truth)).T)
    assert 0.002 * length < drift[-1] < 0.03 * length
    again = drive_odometry(truth, 600_000_000, noise=noise, control_period_s=0.02, seed=1)
    np.testing.assert_array_equal(again.positions(), odom.positions())
    other = drive_odometry(truth, 600_000_000, noise=noise, control_period_s=0.02, seed=2)
    assert not np.array_equal(other.positions(), odom.positions())
