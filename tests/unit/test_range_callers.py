"""The callers of the one range check still reject what they rejected (and accept their bounds):
the parameter dataclasses of the mapper, front end, loop closing, alignment, atlas, follower,
selector and demo, the stereo calibration, and the ZED and marker-map loaders."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import pytest

from robotstack.control.follower import FollowerParams
from robotstack.errors import InputError
from robotstack.localizers.visual.align import AlignmentConfig
from robotstack.localizers.visual.atlas import AtlasConfig
from robotstack.localizers.visual.frontend import FrontEndConfig
from robotstack.localizers.visual.loop_closing import LoopConfig
from robotstack.localizers.visual.mapping import MapperConfig
from robotstack.runtime.demo.settings import DemoSettings
from robotstack.selection import SelectorParams
from robotstack.stereo import StereoCalibration

CALIBRATION = StereoCalibration(672, 376, 350.0, 350.0, 336.0, 188.0, 0.12)

#: (class or instance to replace on, field, rejected values, accepted boundary values).
CASES: list[tuple[Any, str, tuple[Any, ...], tuple[Any, ...]]] = [
    (FrontEndConfig(), "n_features", (49, 50.0, math.nan), (50,)),
    (FrontEndConfig(), "scale_factor", (1.0, 2.01, math.inf), (2.0, 1.01)),
    (FrontEndConfig(), "stereo_max_hamming", (0, 257, True), (1, 256)),
    (FrontEndConfig(), "stereo_ratio", (0.0, 1.1), (1.0,)),
    (FrontEndConfig(), "depth_limit_baselines", (0.0, -1.0, math.inf), (1e-9,)),
    (MapperConfig(), "n_levels", (0, 17), (1, 16)),
    (MapperConfig(), "min_new_points", (-1,), (0,)),
    (MapperConfig(), "cull_found_ratio", (-0.01, 1.01), (0.0, 1.0)),
    (MapperConfig(), "reference_ratios", ((0.5, 0.0), (1.2,)), ((1.0, 0.5),)),
    (MapperConfig(), "reference_radii_px", ((), (3.0, 0.0)), ((1.0,),)),
    (MapperConfig(), "odom_sigma_fraction", (-0.1, math.nan), (0.0,)),
    (LoopConfig(), "min_rank_gap", (1,), (2,)),
    (LoopConfig(), "chain_sigma_fraction", (-1e-9,), (0.0,)),
    (AlignmentConfig(), "min_inlier_ratio", (0.0, 1.5), (1.0,)),
    (AlignmentConfig(), "ransac_iterations", (0,), (1,)),
    (AtlasConfig(), "min_submap_keyframes", (0,), (1,)),
    (AtlasConfig(), "link_tolerance_rad", (0.0,), (0.01,)),
    (FollowerParams(), "heading_threshold_rad", (0.0, 3.15), (math.pi,)),
    (FollowerParams(), "lookahead_m", (0.0, math.inf), (0.1,)),
    (FollowerParams(), "min_speed_m_s", (-0.1,), (0.0,)),
    (SelectorParams(), "window", (0, True, 2.5), (1,)),
    (SelectorParams(), "alpha", (-0.01, 1.01, math.nan), (0.0, 1.0)),
    (SelectorParams(), "removal_factor", (0.99, math.inf), (1.0,)),
    (DemoSettings(), "camera_hz", (0.0, math.nan), (0.5,)),
    (DemoSettings(), "start_m", (-1.0, math.inf), (0.0,)),
    (CALIBRATION, "fx", (0.0, -1.0, math.nan), (1.0,)),
    (CALIBRATION, "cx", (math.inf,), (-5.0,)),
    (CALIBRATION, "width", (0, 672.0), (1,)),
    (CALIBRATION, "baseline_m", (0.0, math.inf), (0.001,)),
]


@pytest.mark.parametrize(
    ("base", "name", "rejected", "accepted"),
    CASES,
    ids=[f"{type(c[0]).__name__}.{c[1]}" for c in CASES],
)
def test_rejects_outside_and_accepts_the_bounds(
    base: Any, name: str, rejected: tuple[Any, ...], accepted: tuple[Any, ...]
) -> None:
    for value in rejected:
        with pytest.raises(InputError) as info:
            dataclasses.replace(base, **{name: value})
        assert info.value.field is not None and info.value.field.startswith(name), value
    for value in accepted:
        assert getattr(dataclasses.replace(base, **{name: value}), name) == value


@pytest.mark.parametrize(
    ("plugin", "options", "message"),
    [
        ("wheel-odometry", {"track_multiplier": 1.6}, r"track_multiplier: must be within \[0.5"),
        ("wheel-odometry", {"left_radius_multiplier": True}, "left_radius_multiplier: must be a"),
        ("zenoh-remote", {"robot": "r", "max_age_s": 0}, "max_age_s: must be > 0"),
        ("zenoh-remote", {"robot": "r", "max_age_s": math.nan}, "max_age_s: must be finite"),
    ],
)
def test_localizer_options_name_the_entry_and_key(
    plugin: str, options: dict[str, object], message: str
) -> None:
    from robotstack.clock import ManualClock
    from robotstack.errors import ConfigError
    from robotstack.localizer_contract import LocalizerContext, LocalizerSpec
    from robotstack.plugins import PluginManager

    spec = LocalizerSpec(
        name="x", plugin=plugin, options=options, base_dir=Path(), source="robot.toml: localizer[1]"
    )
    with pytest.raises(ConfigError, match=rf"^robot\.toml: localizer\[1\]: {message}"):
        PluginManager(autoload=False).create_localizer(spec, LocalizerContext(clock=ManualClock()))


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("width", 640.5, "must be an integer"),
        ("width", None, "must be an integer, got None"),
        ("fx", math.inf, "must be finite"),
        ("fx", "350", "must be a number"),
        ("baseline_m", 0.0, "baseline_m: must be > 0"),
    ],
)
def test_dataset_calibration_names_the_file_and_key(key: str, value: object, message: str) -> None:
    from robotstack.sim.dataset import calibration_from_dict, calibration_to_dict

    data: dict[str, object] = dict(calibration_to_dict(CALIBRATION))
    data[key] = value
    with pytest.raises(InputError, match=message) as info:
        calibration_from_dict(data, source="metadata.json")
    assert str(info.value).startswith("metadata.json: calibration")


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"min_inliers": 0}, "min_inliers: must be > 0, got 0"),
        ({"min_inliers": 2.5}, "min_inliers: must be an integer"),
        ({"max_rms": math.inf}, "max_rms: must be finite"),
        ({"max_rms": True}, "max_rms: must be a number"),
    ],
)
def test_visual_localizer_options_name_the_entry_and_key(
    options: dict[str, object], message: str
) -> None:
    from robotstack.errors import ConfigError
    from robotstack.localizers.visual.localizer import LocalizerConfig

    with pytest.raises(ConfigError, match=rf"^robot\.toml: localizer\[1\]: {message}"):
        LocalizerConfig.from_options(options, source="robot.toml: localizer[1]")


def test_route_points_must_be_finite() -> None:
    from robotstack.config import ConfigView
    from robotstack.errors import ConfigError
    from robotstack.sim.routes import parse_route

    for points in ([[0, 0], [1, math.inf]], [[0, 0], [1, True]]):
        view = ConfigView({"name": "r", "points": points}, source="w.toml", prefix="route[0]")
        with pytest.raises(ConfigError, match=r"^w\.toml: route\[0\]\.points: must be a list"):
            parse_route(view)
