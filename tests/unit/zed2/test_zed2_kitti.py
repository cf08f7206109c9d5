from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from robotstack.clock import ManualClock
from robotstack.datasets.kitti import KittiSource, read_kitti_ground_truth
from robotstack.errors import InputError
from robotstack.kitti import read_kitti_poses, read_kitti_projections
from robotstack.sources import open_source

P0 = "7.0e+02 0 6.0e+02 0 0 7.0e+02 1.8e+02 0 0 0 1 0"
P1 = "7.0e+02 0 6.0e+02 -3.5e+02 0 7.0e+02 1.8e+02 0 0 0 1 0"


def test_shared_kitti_sequence(kitti_dir: Path) -> None:
    source = open_source(f"kitti:{kitti_dir}", clock=ManualClock())
    assert isinstance(source, KittiSource)
    calib = source.calibration
    assert (calib.width, calib.height) == (1241, 376)
    assert calib.fx == pytest.approx(718.856)
    assert calib.baseline_m == pytest.approx(386.1448 / 718.856)
    frames = []
    while (frame := source.read()) is not None:
        frames.append(frame)
    assert len(frames) == len(source) == 51
    assert [f.sequence for f in frames] == list(range(51))
    assert np.all(np.diff([f.stamp_ns for f in frames]) == 100_000_000)  # no times.txt: 10 Hz
    truth = source.ground_truth()
    assert truth is not None and len(truth) == 51
    np.testing.assert_allclose(truth.rows[0], [0, 0, 0, 0, 0, 0, 1], atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(truth.rows[:, 3:], axis=1), 1.0, atol=1e-9)
    assert list(truth.stamps_ns) == [f.stamp_ns for f in frames]
    assert truth.rows[-1, 2] > 10  # the car drives forward along the optical axis (z)


def _folder(root: Path, *, labelled: bool, times: str | None, poses: str | None) -> Path:
    rng = np.random.default_rng(0)
    for name in ("image_0", "image_1"):
        (root / name).mkdir()
        for index in range(3):
            image = rng.integers(0, 256, (40, 64), dtype=np.uint8)
            cv2.imwrite(str(root / name / f"{index:06d}.png"), image)
    calib = f"P0: {P0}\nP1: {P1}\nP2: {P0}\nTr: {P0}\n" if labelled else f"{P0}\n{P1}\n"
    (root / "calib.txt").write_text(calib)
    if times is not None:
        (root / "times.txt").write_text(times)
    if poses is not None:
        (root / "poses.txt").write_text(poses)
    return root


def _pose_line(rotation: np.ndarray, t: tuple[float, float, float]) -> str:
    return " ".join(f"{v:.9e}" for v in np.hstack([rotation, np.array(t)[:, None]]).ravel())


def test_image_0_layout_with_times_and_poses(tmp_path: Path) -> None:
    yaw, _ = cv2.Rodrigues(np.array([0.0, 0.3, 0.0]))
    poses = "\n".join(_pose_line(np.eye(3), (0, 0, i)) for i in range(2))
    poses += "\n" + _pose_line(yaw, (0.1, 0.0, 2.0)) + "\n"
    root = _folder(tmp_path, labelled=True, times="0.0\n0.1037\n0.2075\n", poses=poses)
    source = KittiSource(root, color=True)
    assert source.calibration.baseline_m == pytest.approx(0.5)
    frames = [source.read() for _ in range(3)]
    assert [f.stamp_ns for f in frames if f] == [0, 103_700_000, 207_500_000]
    assert frames[0] is not None and frames[0].color_left is not None
    truth = read_kitti_ground_truth(root)
    assert truth is not None
    # Rotation by 0.3 rad about the camera's y axis: q = (0, sin 0.15, 0, cos 0.15).
    np.testing.assert_allclose(truth.rows[2, 3:], [0, np.sin(0.15), 0, np.cos(0.15)], atol=1e-9)
    np.testing.assert_allclose(truth.rows[2, :3], [0.1, 0.0, 2.0])
    assert list(truth.stamps_ns) == [0, 103_700_000, 207_500_000]
    source.close()
    assert source.read() is None


def test_folder_errors_name_the_file(tmp_path: Path) -> None:
    root = _folder(tmp_path, labelled=False, times="0.0\n0.1\n", poses=None)
    with pytest.raises(InputError, match=r"times.txt: 2 times for 3 frames"):
        KittiSource(root)
    (root / "times.txt").write_text("0.0\n0.2\n0.1\n")
    with pytest.raises(InputError, match=r"times.txt:3: times do not strictly increase"):
        KittiSource(root)
    (root / "times.txt").unlink()
    assert read_kitti_ground_truth(root) is None
    cv2.imwrite(str(root / "image_1" / "000001.png"), np.zeros((40, 60), np.uint8))
    source = KittiSource(root)
    assert source.read() is not None
    with pytest.raises(InputError, match=r"image_1/000001.png: image is 60x40, the sequence 64x40"):
        source.read()
    (root / "image_1" / "000002.png").unlink()
    with pytest.raises(InputError, match="left and right images differ"):
        KittiSource(root)
    with pytest.raises(InputError, match="no image folders"):
        KittiSource(tmp_path / "image_0")


def test_calib_and_pose_errors(tmp_path: Path) -> None:
    calib = tmp_path / "calib.txt"
    calib.write_text(f"P0: {P0}\nP2: {P1}\n")
    with pytest.raises(InputError, match=r"calib\.txt: P1: projection missing"):
        read_kitti_projections(calib)
    calib.write_text(f"P0: {P0}\nP1: 1 2 3\n")
    with pytest.raises(InputError, match=r"calib.txt:2: expected 12 numbers, got 3"):
        read_kitti_projections(calib)
    calib.write_text(f"P0: {P0}\nP1: {P1.replace('-3.5e+02', 'abc')}\n")
    with pytest.raises(InputError, match=r"calib.txt:2: P1: not a number"):
        read_kitti_projections(calib)
    poses = tmp_path / "poses.txt"
    poses.write_text(_pose_line(2 * np.eye(3), (0, 0, 0)) + "\n")
    with pytest.raises(InputError, match=r"poses.txt:1: pose rotation is not orthonormal"):
        read_kitti_poses(poses)
    poses.write_text(_pose_line(np.eye(3), (0, 0, 0)) + "\n")
    with pytest.raises(InputError, match="1 poses for 2 stamps"):
        read_kitti_poses(poses, np.array([0, 1], dtype=np.int64))
