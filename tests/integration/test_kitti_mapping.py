"""Real images: map KITTI frames with the real front end and mapper, compare the keyframe
trajectory with the ground truth (ATE after rigid alignment), localize unseen frames in it.

KITTI has no base_link: the camera is mounted with ``default_camera_mount(0.0)``. Figures are
printed (run with ``-s``); the bounds below are what the mapper achieves with margin, not goals:
the mapped trajectory comes out about 5 % too long on this drive, because its stereo depth is
about 4 % longer than the ground-truth motion implies (see docs/visual-mapping.md).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from robotstack.datasets.kitti import KittiSource, read_kitti_ground_truth
from robotstack.evaluation import accuracy, to_matrices
from robotstack.localizers.visual.frontend import FrontEnd
from robotstack.localizers.visual.geometry3d import invert_pose
from robotstack.localizers.visual.localizer import STEREO_FEATURES, VisualLocalizer
from robotstack.localizers.visual.mapfile import load_map, save_map
from robotstack.localizers.visual.mapping import TrackResult, build_map
from robotstack.localizers.visual.model import StereoFeatures, VisualMap, default_camera_mount

MOUNT = default_camera_mount(0.0)
pytestmark = pytest.mark.slow  # 51 real frames through the front end and the mapper, twice
KITTI_DIR = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "kitti-stereo-seq2"


@pytest.fixture(scope="module")
def kitti() -> tuple[list[StereoFeatures], np.ndarray]:
    """Features of every frame and ground-truth base_link poses (map = first frame)."""
    if not (KITTI_DIR / "calib.txt").is_file():
        pytest.skip(f"real KITTI data not found at {KITTI_DIR} (only present on project machines)")
    source = KittiSource(KITTI_DIR)
    front_end = FrontEnd()
    features = []
    while (frame := source.read()) is not None:
        features.append(front_end.extract(frame))
    gt = read_kitti_ground_truth(KITTI_DIR)
    assert gt is not None and len(gt) == len(features)
    T_world_cam = to_matrices(gt)
    T_map_base = MOUNT @ invert_pose(T_world_cam[0]) @ T_world_cam @ invert_pose(MOUNT)
    return features, T_map_base


def _map(features: list[StereoFeatures], results: list[TrackResult]) -> VisualMap:
    return build_map(
        features,
        calibration=features[0].calibration,
        T_base_cam=MOUNT,
        condition="kitti",
        on_frame=results.append,
    )


def _keyframe_truth(visual_map: VisualMap, features, T_map_base) -> np.ndarray:
    stamps = [f.stamp_ns for f in features]
    return T_map_base[[stamps.index(int(s)) for s in visual_map.kf_stamps_ns]]


def test_map_from_all_frames_follows_the_ground_truth(kitti, tmp_path: Path) -> None:
    features, T_map_base = kitti
    results: list[TrackResult] = []
    visual_map = _map(features, results)
    assert len(results) == len(features)  # every frame tracked (the mapper raises otherwise)
    assert min(r.n_inliers for r in results[1:]) >= 30
    truth = _keyframe_truth(visual_map, features, T_map_base)
    est = visual_map.kf_T_map_cam @ invert_pose(MOUNT)
    raw = accuracy(truth, est, "none")
    aligned = accuracy(truth, est, "se3")
    similar = accuracy(truth, est, "sim3")
    length = float(np.sum(np.linalg.norm(np.diff(visual_map.reference_line, axis=0), axis=1)))
    true_length = float(np.sum(np.linalg.norm(np.diff(truth[:, :3, 3], axis=0), axis=1)))
    print(
        f"\nKITTI all frames: {visual_map.n_keyframes} keyframes, {visual_map.n_points} points; "
        f"keyframe ATE RMSE {raw.position_3d_m.rmse:.3f} m (max {raw.position_3d_m.max:.3f}), "
        f"after SE(3) alignment {aligned.position_3d_m.rmse:.3f} m "
        f"(max {aligned.position_3d_m.max:.3f}); rotation RMSE "
        f"{np.degrees(aligned.rotation_rad.rmse):.2f} deg; length {length:.2f} m vs "
        f"{true_length:.2f} m; after Sim(3) alignment {similar.position_3d_m.rmse:.3f} m "
        f"(scale {similar.scale:.3f})"
    )
    # bounds just under twice the measured figures (0.63 m, 0.67 deg, 0.040 m): a twofold
    # regression fails; SE(3) is dominated by the excerpt's scale disagreement, Sim(3) is not
    assert aligned.position_3d_m.rmse < 1.0
    assert np.degrees(aligned.rotation_rad.rmse) < 1.2
    assert similar.position_3d_m.rmse < 0.075
    assert abs(length / true_length - 1.0) < 0.08
    # the map survives its file format and keeps its reference line
    path = tmp_path / "kitti.map"
    save_map(visual_map, path)
    loaded = load_map(path)
    np.testing.assert_allclose(loaded.reference_line, visual_map.reference_line)
    assert path.stat().st_size / 1e6 / length * 100.0 < 3.0  # MB per 100 m


def test_odd_frames_localize_in_a_map_of_the_even_frames(kitti) -> None:
    features, T_map_base = kitti
    results: list[TrackResult] = []
    visual_map = _map(features[0::2], results)
    localizer = VisualLocalizer(visual_map, name="even")
    est, truth, lost = [], [], []
    for i in range(1, len(features), 2):
        estimate = localizer.update(features[i].stamp_ns, {STEREO_FEATURES: features[i]})
        if estimate.ok and localizer.T_map_base is not None:
            est.append(localizer.T_map_base)
            truth.append(T_map_base[i])
        else:
            lost.append(i)
    aligned = accuracy(np.array(truth), np.array(est), "se3")
    keyframes = accuracy(
        _keyframe_truth(visual_map, features, T_map_base),
        visual_map.kf_T_map_cam @ invert_pose(MOUNT),
        "se3",
    )
    print(
        f"\nKITTI even-frame map: {visual_map.n_keyframes} keyframes, keyframe ATE (SE(3)) "
        f"{keyframes.position_3d_m.rmse:.3f} m; odd frames lost {len(lost)}/25, position RMSE "
        f"after SE(3) alignment {aligned.position_3d_m.rmse:.3f} m"
    )
    assert lost == []
    assert aligned.position_3d_m.rmse < 1.0  # measured 0.63 m (scale-dominated, see above)


def test_every_third_frame_builds_one_map(kitti) -> None:
    """About 3 m and 8 degrees between frames, most stereo matches beyond 40 baselines: the
    wide-baseline fallback's keyframe-stereo hypothesis places the second frame, and the
    distance-scaled point budget keeps the map dense enough to track on."""
    features, T_map_base = kitti
    results: list[TrackResult] = []
    visual_map = _map(features[0::3], results)
    assert len(results) == len(features[0::3])  # every frame tracked (the mapper raises otherwise)
    truth = _keyframe_truth(visual_map, features, T_map_base)
    est = visual_map.kf_T_map_cam @ invert_pose(MOUNT)
    aligned = accuracy(truth, est, "se3")
    similar = accuracy(truth, est, "sim3")
    print(
        f"\nKITTI every 3rd frame: {visual_map.n_keyframes} keyframes, keyframe ATE after SE(3) "
        f"{aligned.position_3d_m.rmse:.3f} m, after Sim(3) {similar.position_3d_m.rmse:.3f} m"
    )
    # just under twice the measured figures (0.860 m, 0.093 m)
    assert aligned.position_3d_m.rmse < 1.7
    assert similar.position_3d_m.rmse < 0.18
