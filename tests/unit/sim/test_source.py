"""The sim StereoSource: ``sim:WORLD?condition=..&route=..``."""

from __future__ import annotations

import pytest

from robotstack.clock import ManualClock
from robotstack.errors import InputError
from robotstack.sim.source import SimSource
from robotstack.sources import open_source
from robotstack.stereo import StereoSource


def test_sim_source_drives_the_route_at_the_set_speed() -> None:
    clock = ManualClock(5_000_000_000)
    source = open_source("sim:office?condition=2&route=quick&fps=2&speed=1.5", clock=clock)
    assert isinstance(source, StereoSource)
    assert isinstance(source, SimSource)
    assert source.condition.name == "midday-closed"
    assert (source.calibration.width, source.calibration.height) == (672, 376)
    frames = []
    for _ in range(3):
        frame = source.read()
        assert frame is not None
        frames.append(frame)
    assert [f.stamp_ns for f in frames] == [5_000_000_000, 5_500_000_000, 6_000_000_000]
    assert [f.sequence for f in frames] == [0, 1, 2]
    route = source.route
    for k, pose in enumerate(source.ground_truth.poses2d()):
        expected = route.pose_at(1.5 * 0.5 * k)
        assert pose.distance_to(expected) < 1e-9
    assert source.T_base_cam[2, 3] == pytest.approx(1.0)
    source.close()
    assert source.read() is None


def test_sim_source_ends_after_the_laps() -> None:
    source = open_source("sim:office?route=quick&fps=1&speed=10", clock=ManualClock())
    assert isinstance(source, SimSource)
    count = 0
    while source.read() is not None:
        count += 1
    assert count == source.frame_count == int(source.route.length_m / 10) + 1


def test_clock_timing_renders_where_the_chair_is_now() -> None:
    clock = ManualClock()
    source = open_source("sim:office?timing=clock&speed=2", clock=clock)
    assert isinstance(source, SimSource)
    clock.advance_s(1.25)
    frame = source.read()
    assert frame is not None and frame.stamp_ns == 1_250_000_000
    assert source.poses[-1].distance_to(source.route.pose_at(2.5)) < 1e-9
    again = source.read()  # the clock did not move: the stamp still increases
    assert again is not None and again.stamp_ns > frame.stamp_ns


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("sim:office?fps=0", "fps"),
        ("sim:office?fps=inf", "fps: must be finite"),
        ("sim:office?laps=-1", "laps: must be > 0"),
        ("sim:office?start_m=-1", "start_m: must be >= 0"),
        ("sim:office?seed=-1", "seed: must be >= 0"),
        ("sim:office?seed=1.5", "seed: not an integer"),
        ("sim:office?seed=%C2%B2", "seed: not an integer"),
        ("sim:office?speed=fast", "speed"),
        ("sim:office?colour=1", "colour"),
        ("sim:office?condition=5", "condition"),
        ("sim:office?route=spiral", "route"),
        ("sim:office?resolution=4K", "resolution"),
        ("sim:office?timing=wall", "timing"),
        ("sim:mars", "world"),
    ],
)
def test_bad_sim_specs_name_the_parameter(spec: str, message: str) -> None:
    with pytest.raises(InputError, match=message):
        open_source(spec, clock=ManualClock())
