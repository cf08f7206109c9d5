"""Localization mode: tracking, relocalization, LOST instead of a wrong pose, plugin wiring."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from posed_scene import CALIB, MOUNT, base_pose, corridor_map, observe, world_points

from robotstack.clock import ManualClock
from robotstack.errors import ConfigError
from robotstack.estimate import Status
from robotstack.geometry import Pose2D
from robotstack.localizer_contract import LocalizerContext, LocalizerSpec
from robotstack.localizers.visual import plugin as visual_plugin
from robotstack.localizers.visual import tracking
from robotstack.localizers.visual.localizer import (
    STEREO_FEATURES,
    LocalizerConfig,
    VisualLocalizer,
)
from robotstack.localizers.visual.mapfile import save_map
from robotstack.localizers.visual.posed_map import map_from_posed_frames
from robotstack.plugins import PluginManager
from robotstack.runtime.pipeline import LocalizationPipeline
from robotstack.stereo import StereoCalibration, StereoFrame


@pytest.fixture(scope="module")
def corridor() -> tuple:
    return corridor_map(seed=1)


def run(loc: VisualLocalizer, xyz, desc, path: list[tuple[float, float, float]], seed: int):
    out = []
    for i, (x, y, yaw) in enumerate(path):
        feats = observe(xyz, desc, base_pose(x, y, yaw) @ MOUNT, seed=seed + i, stamp_ns=i * 10**8)
        out.append(loc.update(feats.stamp_ns, {STEREO_FEATURES: feats}))
    return out


def count_relocalizations(loc: VisualLocalizer) -> list[int]:
    """The stamps of the frames ``loc`` tries to relocalize from now on (filled as it runs)."""
    calls: list[int] = []
    relocalize = loc._relocalize

    def counted(features):  # type: ignore[no-untyped-def]
        calls.append(features.stamp_ns)
        return relocalize(features)

    loc._relocalize = counted  # type: ignore[method-assign]
    return calls


def test_tracks_between_keyframes_accurately(corridor) -> None:
    visual_map, xyz, desc = corridor
    loc = VisualLocalizer(visual_map, name="map1")
    path = [(0.5 + 0.3 * i, 0.15, 0.04) for i in range(60)]
    estimates = run(loc, xyz, desc, path, seed=500)
    assert all(e.ok for e in estimates)
    err = [
        math.hypot(e.pose.x - x, e.pose.y - y) for e, (x, y, _) in zip(estimates, path, strict=True)
    ]
    yaw_err = [abs(e.pose.yaw - yaw) for e, (_, _, yaw) in zip(estimates, path, strict=True)]
    assert max(err) < 0.05 and max(yaw_err) < math.radians(0.5)
    assert all(e.quality >= 100 for e in estimates)
    assert estimates[0].frame == "map1" and estimates[0].source == "map1"
    # the camera is 1 m above base_link: the base pose is back on the floor
    assert abs(loc.T_map_base[2, 3]) < 0.05


def test_tracked_pose_stays_rigid_over_a_long_run(corridor) -> None:
    """Every tracked frame starts from the last pose times the velocity (no RANSAC rotation
    fresh each frame): the rotation must stay orthonormal, not drift by a rounding error
    that doubles frame after frame (the map file refuses such poses, 1e-5)."""
    visual_map, xyz, desc = corridor
    loc = VisualLocalizer(visual_map, name="map1")
    path = [(0.5 + 0.15 * i, 0.15, 0.04 + 0.002 * i) for i in range(120)]
    estimates = run(loc, xyz, desc, path, seed=700)
    assert all(e.ok for e in estimates)
    assert loc.T_map_base is not None
    R = loc.T_map_base[:3, :3]
    assert np.abs(R @ R.T - np.eye(3)).max() < 1e-12


def test_unrelated_map_is_lost_never_ok(corridor) -> None:
    visual_map, _, _ = corridor
    other_xyz, other_desc = world_points(seed=77)
    loc = VisualLocalizer(visual_map, name="wrong")
    estimates = run(loc, other_xyz, other_desc, [(1.0 + i, 0.0, 0.0) for i in range(20)], 900)
    assert all(e.status is Status.LOST for e in estimates)
    assert all(e.pose is None and e.error for e in estimates)


def test_kidnapped_robot_relocalizes_without_a_wrong_pose(corridor) -> None:
    visual_map, xyz, desc = corridor
    loc = VisualLocalizer(visual_map, name="m")
    path = [(2.0 + 0.3 * i, 0.0, 0.0) for i in range(5)] + [
        (30.0 + 0.3 * i, -0.2, 0.3) for i in range(5)
    ]
    estimates = run(loc, xyz, desc, path, seed=1200)
    for e, (x, y, _) in zip(estimates, path, strict=True):
        assert e.ok, e.error
        assert math.hypot(e.pose.x - x, e.pose.y - y) < 0.1


def test_relocalization_draws_p3p_minimal_sets(corridor, monkeypatch) -> None:
    """Relocalization's RANSAC is P3P (4-point draws), tracking's is unchanged."""
    visual_map, xyz, desc = corridor
    seen: list[bool] = []
    real = tracking.pnp_ransac

    def spy(*args, p3p: bool = False, **kwargs):  # type: ignore[no-untyped-def]
        seen.append(p3p)
        return real(*args, p3p=p3p, **kwargs)

    monkeypatch.setattr(tracking, "pnp_ransac", spy)
    loc = VisualLocalizer(visual_map, name="m")
    (estimate,) = run(loc, xyz, desc, [(30.0, -0.2, 0.3)], seed=1250)
    assert estimate.ok, estimate.error
    assert seen and all(seen)


def test_relocalization_of_as_many_inliers_takes_the_better_constrained(
    corridor, monkeypatch
) -> None:
    """Two agreeing candidates with the same inliers: the one with the smaller position sigma
    (larger information) wins, whichever the tracker returned first."""
    visual_map, xyz, desc = corridor
    loc = VisualLocalizer(visual_map, name="m")
    feats = observe(xyz, desc, base_pose(30.0, -0.2, 0.3) @ MOUNT, seed=1260, stamp_ns=0)
    real = loc._tracker.relocalize(
        feats, loc._place.candidates(feats.descriptors), wanted_inliers=0
    )
    assert real and real[0].fit is not None
    good = real[0]
    shifted = good.T_map_cam.copy()
    shifted[:3, 3] += [0.02, 0.0, 0.0]
    weak = replace(
        good,
        T_map_cam=shifted,
        fit=replace(good.fit, information=good.fit.information * 0.8),
    )
    monkeypatch.setattr(loc._tracker, "relocalize", lambda *a, **k: [weak, good])
    estimate = loc.update(0, {STEREO_FEATURES: feats})
    assert estimate.ok, estimate.error
    assert loc.T_map_base is not None
    expected = good.T_map_cam @ np.linalg.inv(MOUNT)
    assert np.allclose(loc.T_map_base[:3, 3], expected[:3, 3])


def test_outside_the_map_is_lost(corridor) -> None:
    visual_map, xyz, desc = corridor
    loc = VisualLocalizer(visual_map, name="m")
    # facing the blank end wall region past the mapped stretch: points unseen by any keyframe
    estimates = run(loc, xyz, desc, [(52.0, 0.0, 0.0), (53.0, 0.0, 0.0)], seed=1300)
    assert not any(e.ok for e in estimates)


def test_repeated_place_is_ambiguous_and_lost() -> None:
    xyz, desc = world_points(seed=5)
    first = xyz[:, 0] < 20.0
    xyz = np.vstack([xyz[first], xyz[first] + [20.0, 0.0, 0.0]])
    desc = np.vstack([desc[first], desc[first]])
    xs = np.arange(0.0, 36.0, 1.0)
    poses = [base_pose(float(x)) @ MOUNT for x in xs]
    feats = [observe(xyz, desc, p, seed=i, stamp_ns=i * 10**9) for i, p in enumerate(poses)]
    visual_map = map_from_posed_frames(feats, poses, T_base_cam=MOUNT)
    loc = VisualLocalizer(visual_map, name="m")
    (estimate,) = run(loc, xyz, desc, [(8.3, 0.0, 0.0)], seed=2000)
    assert estimate.status is Status.LOST
    assert "ambiguous" in estimate.error
    # a prior breaks the tie: tracking from it is fine
    loc.reset(Pose2D(28.3, 0.0, 0.0))
    (estimate,) = run(loc, xyz, desc, [(28.3, 0.0, 0.0)], seed=2001)
    assert estimate.ok and abs(estimate.pose.x - 28.3) < 0.1


def test_calibration_mismatch_and_missing_features_are_lost(corridor) -> None:
    visual_map, xyz, desc = corridor
    loc = VisualLocalizer(visual_map, name="m")
    assert loc.update(0, {}).error == "no stereo features"
    feats = observe(xyz, desc, base_pose(3.0) @ MOUNT, seed=1)
    other = StereoCalibration(1280, 720, 700.0, 700.0, 640.0, 360.0, 0.12)
    bad = type(feats)(**{**feats.__dict__, "calibration": other})
    estimate = loc.update(0, {STEREO_FEATURES: bad})
    assert not estimate.ok and "differs from the map" in estimate.error


def test_pose_jump_against_motion_model_is_refused(corridor) -> None:
    visual_map, xyz, desc = corridor
    config = LocalizerConfig(max_jump_m=0.5)
    loc = VisualLocalizer(visual_map, name="m", config=config)
    run(loc, xyz, desc, [(5.0, 0.0, 0.0), (5.2, 0.0, 0.0)], seed=3000)
    assert loc._tracker._velocity is not None
    # tracking predicts 5.4; the frame is at 9 m: the tracker must not accept a jump; the
    # relocalizer then finds the place afresh (a confirmed, independent solution)
    (estimate,) = run(loc, xyz, desc, [(9.0, 0.0, 0.0)], seed=3100)
    assert estimate.ok and abs(estimate.pose.x - 9.0) < 0.1


def test_config_from_options() -> None:
    config = LocalizerConfig.from_options({"min_inliers": 40, "max_rms": 2}, source="cfg.toml")
    assert config.min_inliers == 40 and config.max_rms == 2
    with pytest.raises(ConfigError, match=r"cfg\.toml: bogus"):
        LocalizerConfig.from_options({"bogus": 1}, source="cfg.toml")
    with pytest.raises(ConfigError, match="min_inliers"):
        LocalizerConfig.from_options({"min_inliers": 2.5}, source="cfg.toml")
    with pytest.raises(ConfigError, match="ransac_px"):
        LocalizerConfig.from_options({"ransac_px": -1.0}, source="cfg.toml")


def test_plugin_front_end_runs_once_for_all_maps(corridor, tmp_path: Path, monkeypatch) -> None:
    visual_map, xyz, desc = corridor
    save_map(visual_map, tmp_path / "a.map")
    save_map(visual_map, tmp_path / "b.map")
    calls = []

    def fake_extract(self, frame: StereoFrame):
        calls.append(frame.sequence)
        return observe(xyz, desc, base_pose(4.0) @ MOUNT, seed=frame.sequence)

    monkeypatch.setattr(visual_plugin.FrontEnd, "extract", fake_extract)
    manager = PluginManager(autoload=False)
    specs = [
        LocalizerSpec("a", "visual-sparse-map", {"map": "a.map"}, base_dir=tmp_path),
        LocalizerSpec(
            "b", "visual-sparse-map", {"map": "b.map", "frame": "shared"}, base_dir=tmp_path
        ),
    ]
    pipeline = LocalizationPipeline(
        manager=manager, specs=specs, context=LocalizerContext(clock=ManualClock())
    )
    image = np.zeros((CALIB.height, CALIB.width), np.uint8)
    for seq in range(3):
        estimates = pipeline.process(
            seq, {"stereo_frame": StereoFrame(seq, image, image, CALIB, seq)}
        )
        assert set(estimates) == {"a", "b"}
        assert all(e.ok for e in estimates.values())
    assert calls == [0, 1, 2]
    assert estimates["b"].frame == "shared"
    assert abs(estimates["a"].pose.x - 4.0) < 0.1


def test_plugin_factory_errors(tmp_path: Path) -> None:
    context = LocalizerContext(clock=ManualClock())
    with pytest.raises(ConfigError, match="map"):
        visual_plugin.create_visual_localizer(LocalizerSpec("a", "visual-sparse-map", {}), context)
    with pytest.raises(ConfigError, match="visual_frontend: bogus"):
        visual_plugin.frontend_config({"bogus": 1})
    assert visual_plugin.frontend_config({"n_features": 800}).n_features == 800


def test_covariance_reported_and_uncertain_pose_refused(corridor) -> None:
    visual_map, xyz, desc = corridor
    loc = VisualLocalizer(visual_map, name="m")
    (estimate,) = run(loc, xyz, desc, [(6.0, 0.0, 0.0)], seed=4000)
    cov = estimate.covariance
    assert cov is not None and np.all(np.linalg.eigvalsh(cov) > 0)
    assert math.sqrt(cov[0, 0]) < 0.05 and math.sqrt(cov[2, 2]) < math.radians(1.0)
    strict = VisualLocalizer(
        visual_map, name="m", config=LocalizerConfig(max_position_sigma_m=1e-5)
    )
    (estimate,) = run(strict, xyz, desc, [(6.0, 0.0, 0.0)], seed=4000)
    assert not estimate.ok and "too uncertain" in estimate.error


def test_lost_map_relocalizes_at_the_interval_and_at_once_after_tracking(corridor) -> None:
    visual_map, xyz, desc = corridor
    other_xyz, other_desc = world_points(seed=78)
    loc = VisualLocalizer(visual_map, name="m", config=LocalizerConfig(reloc_interval_s=0.3))
    calls = count_relocalizations(loc)

    def frame(x: float, i: int, world: tuple) -> dict:  # type: ignore[type-arg]
        feats = observe(*world, base_pose(x, 0.0, 0.0) @ MOUNT, seed=3000 + i, stamp_ns=i * 10**8)
        return {STEREO_FEATURES: feats}

    unseen = (other_xyz, other_desc)
    lost = [loc.update(i * 10**8, frame(1.0, i, unseen)) for i in range(7)]  # 0.0 .. 0.6 s
    assert not any(e.ok for e in lost)
    assert calls == [0, 3 * 10**8, 6 * 10**8]  # the first lost frame, then every 0.3 s
    assert "next relocalization in 0.20 s" in lost[1].error
    back = loc.update(7 * 10**8, frame(2.0, 7, (xyz, desc)))
    assert not back.ok and calls[-1] == 6 * 10**8  # 0.1 s after the last try: deferred
    found = [loc.update(i * 10**8, frame(2.0 + 0.3 * (i - 8), i, (xyz, desc))) for i in (9, 10)]
    assert all(e.ok for e in found) and calls[-1] == 9 * 10**8
    # tracking that fails right after a relocalization tries again at once
    assert not loc.update(11 * 10**8, frame(2.6, 11, unseen)).ok
    assert calls[-1] == 11 * 10**8


def test_motion_model_scales_with_the_frame_interval(corridor) -> None:
    # 0.3 m per 0.1 s, then a frame 0.3 s later at +0.9 m: the prediction must be scaled by
    # the interval, or the tracked pose would lie 0.6 m beyond it (over max_jump_m) and the
    # frame would go to relocalization
    visual_map, xyz, desc = corridor
    loc = VisualLocalizer(visual_map, name="m", config=LocalizerConfig(max_jump_m=0.35))
    calls = count_relocalizations(loc)
    estimates = []
    for i, (x, stamp_s) in enumerate([(2.0, 0.0), (2.3, 0.1), (2.6, 0.2), (3.5, 0.5)]):
        feats = observe(
            xyz, desc, base_pose(x, 0.0, 0.0) @ MOUNT, seed=6000 + i, stamp_ns=round(stamp_s * 1e9)
        )
        estimates.append(loc.update(feats.stamp_ns, {STEREO_FEATURES: feats}))
    assert all(e.ok for e in estimates)
    assert abs(estimates[-1].pose.x - 3.5) < 0.05
    assert calls == [0]  # only the first frame relocalized: the rest were tracked
    assert loc._tracker.localization_only
