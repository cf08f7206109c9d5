"""Real images: localize KITTI frames in a map built from other frames of the same drive.

Map from the even frames (at their ground-truth poses), localize the odd frames, which the map
never saw (about a metre from the nearest keyframe): every odd frame must be localized with a
position RMSE below 0.15 m after rigid alignment. Also the papers' "same data" check: localizing
the mapping frames themselves. Runs through the map file and the ``localize``/``eval`` CLIs.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from robotstack.cli.eval import eval_command
from robotstack.cli.localize import localize
from robotstack.datasets.kitti import KittiSource, read_kitti_ground_truth
from robotstack.evaluation import evaluate, to_matrices
from robotstack.localizers.visual.frontend import FrontEnd
from robotstack.localizers.visual.localizer import STEREO_FEATURES, VisualLocalizer
from robotstack.localizers.visual.mapfile import load_map, map_summary, save_map
from robotstack.localizers.visual.model import StereoFeatures, default_camera_mount
from robotstack.localizers.visual.posed_map import map_from_posed_frames
from robotstack.tum import read_tum, trajectory_from_matrices, write_tum

MOUNT = default_camera_mount(0.0)  # KITTI has no base_link: the camera turned to REP-103 axes
pytestmark = pytest.mark.slow  # ~30 s: 51 real frames through the front end, twice
KITTI_DIR = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "kitti-stereo-seq2"


@pytest.fixture(scope="module")
def kitti() -> tuple[Path, list[StereoFeatures], np.ndarray]:
    """Folder, features of every frame, and ground-truth T_map_cam (map = first base_link)."""
    if not (KITTI_DIR / "calib.txt").is_file():
        pytest.skip(f"real KITTI data not found at {KITTI_DIR} (only present on project machines)")
    directory = KITTI_DIR
    source = KittiSource(directory)
    front_end = FrontEnd()
    features = []
    while (frame := source.read()) is not None:
        features.append(front_end.extract(frame))
    gt = read_kitti_ground_truth(directory)
    assert gt is not None and len(gt) == len(features)
    T_world_cam = to_matrices(gt)
    T_map_cam = MOUNT @ np.linalg.inv(T_world_cam[0]) @ T_world_cam
    return directory, features, T_map_cam


@pytest.fixture(scope="module")
def even_map(kitti, tmp_path_factory: pytest.TempPathFactory) -> Path:
    _, features, T_map_cam = kitti
    visual_map = map_from_posed_frames(
        features[0::2], list(T_map_cam[0::2]), T_base_cam=MOUNT, condition="kitti-even"
    )
    path = tmp_path_factory.mktemp("maps") / "even.map"
    save_map(visual_map, path)
    return path


def localize_frames(map_path: Path, kitti, indices: range):
    _, features, T_map_cam = kitti
    loc = VisualLocalizer(load_map(map_path), name="even")
    stamps, est, gt, lost = [], [], [], []
    for i in indices:
        estimate = loc.update(features[i].stamp_ns, {STEREO_FEATURES: features[i]})
        if not estimate.ok:
            lost.append((i, estimate.error))
            continue
        stamps.append(features[i].stamp_ns)
        est.append(loc.T_map_base)
        gt.append(T_map_cam[i] @ np.linalg.inv(MOUNT))
    stamps_a = np.array(stamps, dtype=np.int64)
    return (
        lost,
        trajectory_from_matrices(stamps_a, np.array(est).reshape(-1, 4, 4)),
        trajectory_from_matrices(stamps_a, np.array(gt).reshape(-1, 4, 4)),
    )


def test_odd_frames_localize_in_the_even_map(even_map: Path, kitti) -> None:
    lost, est, gt = localize_frames(even_map, kitti, range(1, len(kitti[1]), 2))
    assert lost == []
    result = evaluate(gt, est, alignments=("none", "se3"))
    raw, aligned = result.accuracy
    print(
        f"odd frames: {result.localized}/{result.tries} localized, RMSE raw "
        f"{raw.position_3d_m.rmse:.3f} m, aligned {aligned.position_3d_m.rmse:.3f} m, max "
        f"{aligned.position_3d_m.max:.3f} m, rotation RMSE "
        f"{np.degrees(raw.rotation_rad.rmse):.2f} deg"
    )
    # just under twice the measured 0.032 m / 0.036 m: a twofold regression fails
    assert aligned.position_3d_m.rmse < 0.064
    assert raw.position_3d_m.rmse < 0.072
    assert raw.rotation_rad.max < np.radians(2.0)


def test_same_data_localizes_the_mapping_frames(even_map: Path, kitti) -> None:
    lost, est, gt = localize_frames(even_map, kitti, range(0, len(kitti[1]), 2))
    assert lost == []
    (raw,) = evaluate(gt, est).accuracy
    print(f"same data: RMSE {raw.position_3d_m.rmse:.3f} m, max {raw.position_3d_m.max:.3f} m")
    assert raw.position_3d_m.rmse < 0.012  # measured 0.006 m


def test_map_is_small_and_cli_round_trip(even_map: Path, kitti, tmp_path: Path) -> None:
    directory = kitti[0]
    route_m = float(map_summary(load_map(even_map))["route_length_m"])
    size_per_100m = even_map.stat().st_size / route_m * 100.0
    print(f"map file {even_map.stat().st_size / 1e3:.0f} kB for {route_m:.0f} m")
    assert size_per_100m < 3e6
    runner = CliRunner()
    out = tmp_path / "out"
    result = runner.invoke(
        localize,
        [
            "--map",
            f"even={even_map}",
            "--source",
            f"kitti:{directory}",
            "--out",
            str(out),
            "--frames",
            "1::2",
        ],
    )
    assert result.exit_code == 0, result.output
    tum_lines = (out / "even.tum").read_text().splitlines()
    assert len(tum_lines) == len(range(1, len(kitti[1]), 2))
    assert (out / "status.csv").read_text().count(",ok,") == len(tum_lines)
    result = runner.invoke(
        eval_command,
        [
            "--gt",
            str(directory / "poses.txt"),
            "--est",
            str(out / "even.tum"),
            "--kitti",
            "--align",
            "--frames",
            "1::2",
            "--json",
        ],
    )
    assert result.exit_code == 0, result.output
    metrics = json.loads(result.output)
    assert metrics["failure_ratio"] == 0.0
    assert metrics["accuracy"]["se3"]["position_3d_m"]["rmse"] < 0.064  # the odd frames: 0.032 m


def test_localize_in_the_mappers_map(kitti) -> None:
    """The mapper's map of the whole drive (``build_map``; its tracking needs the 1 m frame
    spacing): every frame localizes, and at keyframe stamps the localized pose agrees with the
    map's own keyframe pose (the map's drift against ground truth is the mapper's figure)."""
    from robotstack.localizers.visual.mapping import build_map

    _directory, features, _ = kitti
    visual_map = build_map(
        features, calibration=features[0].calibration, T_base_cam=MOUNT, condition="all"
    )
    keyframe_of = {int(s): k for k, s in enumerate(visual_map.kf_stamps_ns)}
    loc = VisualLocalizer(visual_map, name="built")
    errors, lost = [], []
    for f in features:
        estimate = loc.update(f.stamp_ns, {STEREO_FEATURES: f})
        if not estimate.ok:
            lost.append(f.sequence)
        elif f.stamp_ns in keyframe_of:
            ref = visual_map.kf_T_map_cam[keyframe_of[f.stamp_ns]] @ np.linalg.inv(MOUNT)
            errors.append(float(np.linalg.norm(loc.T_map_base[:3, 3] - ref[:3, 3])))
    rmse = float(np.sqrt(np.mean(np.square(errors))))
    print(f"mapper's map: {len(errors)} keyframes, RMSE vs keyframe poses {rmse:.3f} m")
    assert lost == []
    assert len(errors) == visual_map.n_keyframes
    assert rmse < 0.018  # measured 0.009 m


def test_localize_with_odometry_runs_the_selector(even_map: Path, kitti, tmp_path: Path) -> None:
    """``localize --odom``: the selector runs over the maps' trajectories and the odometry
    (ground truth with a 1 % scale error): after w steps every frame selects, close to the truth."""
    directory, features, T_map_cam = kitti
    T_map_base = T_map_cam @ np.linalg.inv(MOUNT)
    stamps = np.array([f.stamp_ns for f in features], dtype=np.int64)
    odometry = tmp_path / "odom.tum"
    scaled = T_map_base.copy()
    scaled[:, :3, 3] *= 1.01  # 1 % odometry scale error
    write_tum(odometry, trajectory_from_matrices(stamps, scaled))
    out = tmp_path / "sel"
    result = CliRunner().invoke(
        localize,
        [
            "--map",
            f"a={even_map}",
            "--map",
            f"b={even_map}",
            "--source",
            f"kitti:{directory}",
            "--out",
            str(out),
            "--frames",
            "1::2",
            "--odom",
            str(odometry),
            "--window",
            "3",
        ],
    )
    assert result.exit_code == 0, result.output
    selected = read_tum(out / "selected.tum")
    frames = len(range(1, len(features), 2))
    assert len(selected) == frames - 3  # every step after the window's warm-up selects
    rows = (out / "trace.csv").read_text().splitlines()
    assert len(rows) == frames + 1
    truth = {int(s): T[:2, 3] for s, T in zip(stamps, T_map_base, strict=True)}
    errors = [
        np.linalg.norm(p[:2] - truth[int(s)])
        for s, p in zip(selected.stamps_ns, selected.positions(), strict=True)
    ]
    assert max(errors) < 0.3
