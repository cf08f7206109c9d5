"""``robotstack map build --trajectory/--frames-trajectory`` and ``map info --keyframes-tum`` on
real KITTI frames: one TUM row per keyframe / per frame, with the source's stamps, parsing back
to the map's own poses (base_link or camera)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from robotstack.cli.map import map_group
from robotstack.evaluation import to_matrices
from robotstack.localizers.visual.geometry3d import invert_pose
from robotstack.localizers.visual.mapfile import load_map
from robotstack.tum import read_tum

pytestmark = pytest.mark.slow  # 12 real frames through the front end and the mapper
KITTI_DIR = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "kitti-stereo-seq2"
FRAMES = 12


def _invoke(args: list[str]) -> str:
    result = CliRunner().invoke(map_group, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return result.output


def test_keyframe_and_frame_trajectories(tmp_path: Path) -> None:
    if not (KITTI_DIR / "calib.txt").is_file():
        pytest.skip(f"real KITTI data not found at {KITTI_DIR} (only present on project machines)")
    out, kf_tum, frames_tum = tmp_path / "k.map", tmp_path / "kf.tum", tmp_path / "tum/frames.tum"
    build = [
        "build",
        "--source",
        f"kitti:{KITTI_DIR}",
        "--out",
        str(out),
        "--frames",
        f"0:{FRAMES}",
        "--trajectory",
        str(kf_tum),
        "--frames-trajectory",
        str(frames_tum),
    ]
    log = _invoke(build)
    assert "floor prior off (default for this source)" in log
    assert "tracking: init 1, motion" in log
    visual_map = load_map(out)

    keyframes = read_tum(kf_tum)
    assert list(keyframes.stamps_ns) == list(visual_map.kf_stamps_ns)
    T_map_base = visual_map.kf_T_map_cam @ invert_pose(visual_map.T_base_cam)
    np.testing.assert_allclose(to_matrices(keyframes), T_map_base, atol=1e-6)

    frames = read_tum(frames_tum)  # times.txt absent: KITTI's 0.1 s per frame
    assert list(frames.stamps_ns) == [i * 100_000_000 for i in range(FRAMES)]
    kf_rows = np.searchsorted(frames.stamps_ns, keyframes.stamps_ns)
    # tracked poses, before local BA moved the keyframes: near, not equal
    assert np.max(np.abs(frames.positions()[kf_rows] - keyframes.positions())) < 0.5

    again = CliRunner().invoke(map_group, build)
    assert again.exit_code == 2 and "exists; pass --force" in again.output
    _invoke([*build, "--force"])  # rebuilt over the old files

    from_info = tmp_path / "info.tum"
    _invoke(["info", str(out), "--keyframes-tum", str(from_info), "--trajectory-frame", "camera"])
    camera = read_tum(from_info)
    assert list(camera.stamps_ns) == list(visual_map.kf_stamps_ns)
    np.testing.assert_allclose(to_matrices(camera), load_map(out).kf_T_map_cam, atol=1e-6)
    refused = CliRunner().invoke(map_group, ["info", str(out), "--keyframes-tum", str(from_info)])
    assert refused.exit_code == 2
