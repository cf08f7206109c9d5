"""``robotstack sim maps``: the four condition maps a simulated robot TOML names, in one frame."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from robotstack.cli.sim import sim
from robotstack.localizers.visual.mapfile import load_map

pytestmark = pytest.mark.slow  # renders 4 x ~47 frames


def test_writes_four_maps_in_one_frame_and_reuses_the_cache(tmp_path: Path) -> None:
    out, cache = tmp_path / "maps", tmp_path / "cache"
    # the surveyed maps: built on the same stations along the route, so their reference lines
    # coincide (the mapper's default maps choose their own keyframes and drift)
    args = [
        "maps",
        "--route",
        "quick",
        "--mapper",
        "posed",
        "--out",
        str(out),
        "--cache",
        str(cache),
    ]
    first = CliRunner().invoke(sim, args, catch_exceptions=False)
    assert first.exit_code == 0, first.output
    files = sorted(out.glob("*.map"))
    assert [f.name for f in files] == [f"sim-office-cond{c}.map" for c in (1, 2, 3, 4)]
    maps = [load_map(f) for f in files]
    assert [m.condition for m in maps] == ["1", "2", "3", "4"]
    reference = maps[0].reference_line[:, :2]
    for other in maps[1:]:
        # built on the same stations along the route, in map 1's frame
        assert np.max(np.linalg.norm(other.reference_line[:, :2] - reference, axis=1)) < 0.2
    line_length = np.sum(np.linalg.norm(np.diff(reference, axis=0), axis=1))
    assert 12.0 < line_length < 16.0  # the ~14 m quick route
    cached = sorted(p.name for p in cache.iterdir())
    written = [f.read_bytes() for f in files]
    again = CliRunner().invoke(sim, args, catch_exceptions=False)
    assert again.exit_code == 0, again.output
    assert sorted(p.name for p in cache.iterdir()) == cached
    assert [f.read_bytes() for f in files] == written  # nothing rebuilt
