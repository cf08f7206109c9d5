"""Conditions: the window side changes, the far side barely does; views suit ORB and stereo."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from robotstack.geometry import Pose2D
from robotstack.sim.appearance import appearance_of
from robotstack.sim.proxy import LocalizationProxy
from robotstack.sim.renderer import StereoRenderer
from robotstack.sim.world import World

#: Stations (m) on the loop: the south (far) leg runs x = 4..20 at y = 2.5 heading east, the
#: north (window) leg x = 20..4 at y = 9.5 heading west.
FAR_SIDE_M = (4.0, 8.0, 12.0)
WINDOW_SIDE_M = (29.0, 33.0, 37.0)


def _zncc(a: np.ndarray, b: np.ndarray) -> float:
    x = a.astype(np.float64) - a.mean()
    y = b.astype(np.float64) - b.mean()
    return float((x * y).sum() / np.sqrt((x * x).sum() * (y * y).sum()))


def _clean(renderer: StereoRenderer, world: World, condition: int, station: float) -> np.ndarray:
    pose = Pose2D(*world.route("loop").pose_at(station).as_array())
    appearance = appearance_of(world, world.condition(condition))
    return renderer.render_eye(appearance, renderer.camera_pose(pose)).image


def test_stations_lie_on_the_sides_they_claim(office: World) -> None:
    loop = office.route("loop")
    assert all(loop.pose_at(s).y == pytest.approx(2.5) for s in FAR_SIDE_M)
    assert all(loop.pose_at(s).y == pytest.approx(9.5) for s in WINDOW_SIDE_M)


def test_window_side_changes_between_conditions_and_far_side_barely(
    office: World, office_renderer: StereoRenderer
) -> None:
    """Zero-mean normalised cross-correlation of the same view under two conditions (noise-free):
    insensitive to a global gain, so it measures changes of structure."""
    pairs = [(1, 2), (1, 3), (1, 4), (2, 3), (2, 4), (3, 4)]
    for a, b in pairs:
        far = np.mean(
            [
                _zncc(_clean(office_renderer, office, a, s), _clean(office_renderer, office, b, s))
                for s in FAR_SIDE_M
            ]
        )
        window = np.mean(
            [
                _zncc(_clean(office_renderer, office, a, s), _clean(office_renderer, office, b, s))
                for s in WINDOW_SIDE_M
            ]
        )
        assert far > 0.85, (a, b, far)
        if (a, b) == (3, 4):  # both night: only the dark windows differ
            assert window < far
        elif (a, b) == (1, 2):  # both day: the blinds and the sun differ, the bookcases do not
            # (they stand in the same place and fill much of the view near them: 0.805 against
            # 0.984 on the far side, measured)
            assert window < 0.85, (a, b, window)
            assert window < far - 0.15, (a, b, window, far)
        else:  # daylight, sun patches or blinds differ: the window side looks different
            assert window < 0.8, (a, b, window)
            assert window < far - 0.2, (a, b, window, far)


def test_blinds_replace_what_the_windows_show(office: World) -> None:
    window = next(i for i, s in enumerate(office.surfaces) if s.slot == "window")
    shown = {c.id: appearance_of(office, c).surfaces[window].texture for c in office.conditions}
    assert shown == {1: "outdoor_day", 2: "blinds_day", 3: "outdoor_night", 4: "blinds_night"}
    open_day = appearance_of(office, office.condition(1)).surfaces[window].levels[0]
    closed_day = appearance_of(office, office.condition(2)).surfaces[window].levels[0]
    assert _zncc(open_day, closed_day) < 0.5


def test_night_is_darker_and_noisier_on_the_window_side(
    office: World, office_renderer: StereoRenderer
) -> None:
    day = np.mean([_clean(office_renderer, office, 2, s).mean() for s in WINDOW_SIDE_M])
    night = np.mean([_clean(office_renderer, office, 4, s).mean() for s in WINDOW_SIDE_M])
    far_day = np.mean([_clean(office_renderer, office, 2, s).mean() for s in FAR_SIDE_M])
    far_night = np.mean([_clean(office_renderer, office, 4, s).mean() for s in FAR_SIDE_M])
    assert night < 0.7 * day
    assert far_night > 0.8 * far_day
    assert office.condition(4).noise_sigma > office.condition(2).noise_sigma


def test_frames_are_deterministic_for_a_seed(office: World) -> None:
    pose = office.route("loop").pose_at(10.0)
    condition = office.condition(3)
    one = StereoRenderer(office, seed=5).render(pose, condition, sequence=7)
    two = StereoRenderer(office, seed=5).render(pose, condition, sequence=7)
    other = StereoRenderer(office, seed=6).render(pose, condition, sequence=7)
    np.testing.assert_array_equal(one.left, two.left)
    np.testing.assert_array_equal(one.right, two.right)
    assert not np.array_equal(one.left, other.left)
    # Noise differs between frames and eyes but only by noise: sigma as configured.
    next_frame = StereoRenderer(office, seed=5).render(pose, condition, sequence=8)
    residual = one.left.astype(np.float64) - next_frame.left.astype(np.float64)
    assert np.std(residual) == pytest.approx(np.sqrt(2) * condition.noise_sigma, rel=0.15)


def test_orb_finds_plenty_of_features_along_the_route(
    office: World, office_renderer: StereoRenderer
) -> None:
    orb = cv2.ORB.create(nfeatures=2000, scaleFactor=1.2, nlevels=8)
    loop = office.route("loop")
    counts = []
    for station in np.arange(0.0, loop.length_m, 7.0):
        for condition in (1, 4):
            frame = office_renderer.render(
                loop.pose_at(float(station)), office.condition(condition)
            )
            counts.append(len(orb.detect(frame.left, None)))
    assert min(counts) > 500, counts


def test_views_see_textured_surfaces_between_1_and_8_m(
    office: World, office_renderer: StereoRenderer
) -> None:
    appearance = appearance_of(office, office.condition(1))
    for route in ("loop", "quick"):
        for pose in office.route(route).sample(2.5):
            eye = office_renderer.render_eye(appearance, office_renderer.camera_pose(Pose2D(*pose)))
            depth = eye.depth_m()
            in_range = (depth > 1.0) & (depth < 8.0)
            assert in_range.mean() > 0.5, (route, pose)
            # Texture there: local contrast, not flat paint (the window side's plain floor and
            # cabinet doors show mostly the light falling on them, so not everywhere).
            gradient = np.abs(np.diff(eye.image.astype(np.int16), axis=1))[:, :][in_range[:, 1:]]
            assert np.mean(gradient > 8) > 0.05


def test_stereo_matching_recovers_the_true_disparity(
    office: World, office_renderer: StereoRenderer
) -> None:
    cal = office_renderer.calibration
    matcher = cv2.StereoSGBM_create(
        minDisparity=0, numDisparities=64, blockSize=7, uniquenessRatio=10
    )
    for station in (6.0, 31.0):
        view = office_renderer.render_view(
            office.route("loop").pose_at(station), office.condition(2)
        )
        disparity = matcher.compute(view.left, view.right).astype(np.float32) / 16.0
        truth = cal.fx * cal.baseline_m / view.clean_left.depth_m()
        valid = (disparity > 0) & (truth > 6.0) & (truth < 60.0)  # depths 0.7 .. 7 m
        assert valid.mean() > 0.4
        good = np.abs(disparity - truth)[valid] < 1.0
        assert good.mean() > 0.85, (station, good.mean())


def test_mismatched_maps_lose_the_window_side_but_not_the_far_side(
    office_renderer: StereoRenderer,
) -> None:
    """The demo's premise, checked without a map builder (see robotstack.sim.proxy)."""
    proxy = LocalizationProxy(office_renderer)
    conditions = [1, 2, 3]
    far, _ = proxy.table((8.0,), conditions)
    window, _ = proxy.table((32.0, 36.0), conditions)
    for i, a in enumerate(conditions):
        assert window[i, i] > 150 and far[i, i] > 150  # matched maps localize on both sides
        for j, b in enumerate(conditions):
            if i != j:
                assert far[i, j] > 0.6 * far[j, j], (i, j, far)
                same_time = office_renderer.world.condition(a).time_of_day == (
                    office_renderer.world.condition(b).time_of_day
                )
                # blinds open vs closed by day: the partition stands in the same place, its
                # panels match; day vs night: it stands 2.2 m away, almost nothing matches
                limit = 0.6 if same_time else 0.1
                assert window[i, j] < limit * window[j, j], (i, j, window)


def test_furniture_casts_shadows(office: World) -> None:
    from robotstack.sim.appearance import blocked_by_boxes, smooth_illumination

    island = next(b for b in office.boxes if b.name == "island_west")
    behind = np.array([[7.0, 9.0, 0.0], [7.0, 3.0, 0.0]])  # window side, far side of the island
    lamp = np.array([7.0, 2.0, 2.9])  # a far-side ceiling lamp
    assert blocked_by_boxes((island,), behind, lamp).tolist() == [True, False]
    # A point on the island's own face is not shadowed by it.
    face = np.array([[7.0, 4.5, 1.0]])
    assert not blocked_by_boxes((island,), face, lamp).any()
    # Far-side floor: the same light whether the window side is in sun or at night.
    floor = office.surfaces[0]
    points = np.array([[x, 2.5, 0.0] for x in np.linspace(3, 21, 10)])
    day = smooth_illumination(office, office.condition(1), floor, points)
    night = smooth_illumination(office, office.condition(3), floor, points)
    change = np.abs(day - night) / day
    assert change.max() < 0.15 and change.mean() < 0.06, change


def test_the_partition_stands_elsewhere_at_night(
    office: World, office_renderer: StereoRenderer
) -> None:
    """Two mobile bookcases: beside the north leg in bay 2 by day, parked 2.2 m further west at
    night, so a map of the other time of day sees the same shelves 2.2 m away."""
    index = {s.name: i for i, s in enumerate(office.surfaces)}
    for name in ("partition", "partition_south"):
        day, night = index[f"{name}_day"], index[f"{name}_night"]
        assert np.array_equal(office.albedo(day, "shelves"), office.albedo(night, "shelves"))
        shift = office.surfaces[night].origin[0] - office.surfaces[day].origin[0]
        assert shift == pytest.approx(-2.2)
    T_world_cam = office_renderer.camera_pose(Pose2D(9.0, 9.5, np.pi))
    cal = office_renderer.calibration
    point = np.linalg.inv(T_world_cam) @ np.array([6.6, 11.0, 1.0, 1.0])  # on the day panels
    u, v = (
        round(cal.fx * point[0] / point[2] + cal.cx),
        round(cal.fy * point[1] / point[2] + cal.cy),
    )
    for condition in office.conditions:
        view = office_renderer.render_eye(appearance_of(office, condition), T_world_cam)
        depth_m = float(view.depth_m()[v, u])
        if condition.time_of_day == "midday":
            assert depth_m == pytest.approx(point[2], abs=0.02), condition.label
        else:  # the panels are not there: the view goes past, towards the windows
            assert depth_m > point[2] + 1.0, condition.label
