"""Real images: ``map build`` (submaps by default) on the KITTI excerpt every 4th frame (about
4 m and 10 degrees apart), where ``build_map`` loses track at its second frame. The car never
comes back, so no place is recognised: the build keeps every submap big enough to localize in
as its own map, logs and stores why, and exits 1 (see docs/visual-mapping.md, "Lost while
mapping: submaps")."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from robotstack.cli.map import map_group
from robotstack.datasets.kitti import read_kitti_ground_truth
from robotstack.evaluation import accuracy, associate, to_matrices
from robotstack.localizers.visual.mapfile import load_map

pytestmark = pytest.mark.slow  # 17 real frames through the front end, mapper and relocalizer
KITTI_DIR = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "kitti-stereo-seq2"


def test_every_fourth_frame_gives_logged_submaps(tmp_path: Path) -> None:
    if not (KITTI_DIR / "calib.txt").is_file():
        pytest.skip(f"real KITTI data not found at {KITTI_DIR} (only present on project machines)")
    out = tmp_path / "kitti4.map"
    args = ["build", "--source", f"kitti:{KITTI_DIR}", "--frames", "::4"]
    result = CliRunner().invoke(map_group, [*args, "--out", str(out)])
    assert result.exit_code == 1, result.output
    assert "[lost] frame 4: submap 0 lost track" in result.output
    separate = sorted(tmp_path.glob("kitti4.submap*.map"))
    assert separate and "[separate]" in result.output
    maps = [load_map(p) for p in [out, *separate]]
    assert maps[0].n_keyframes >= max(m.n_keyframes for m in maps)  # the largest at --out
    stamps = np.concatenate([m.kf_stamps_ns for m in maps])
    assert len(np.unique(stamps)) == len(stamps)  # no frame in two maps
    for m in maps:
        assert m.build_events == maps[0].build_events
        assert {e.kind for e in m.build_events} >= {"lost", "submap", "separate"}
    truth = read_kitti_ground_truth(KITTI_DIR)
    assert truth is not None
    ates = []
    for path, m in zip([out, *separate], maps, strict=True):
        match = associate(truth.stamps_ns, m.kf_stamps_ns, max_dt_ns=1_000_000)
        ok = match >= 0
        ates.append(accuracy(to_matrices(truth)[ok], m.kf_T_map_cam[match[ok]], "se3"))
        print(f"{path.name}: {m.n_keyframes} keyframes, ATE {ates[-1].position_3d_m.rmse:.3f} m")
    assert ates[0].position_3d_m.rmse < 0.6  # measured 0.354 m: a margin, not a goal
