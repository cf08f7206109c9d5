from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robotstack.errors import InputError
from robotstack.geometry import Pose2D
from robotstack.tum import Trajectory, read_tum, write_tum


@settings(max_examples=30, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(-100, 100), st.floats(-100, 100), st.floats(-3.1, 3.1)),
        min_size=1,
        max_size=20,
    )
)
def test_roundtrip_planar(
    tmp_path_factory: pytest.TempPathFactory, values: list[tuple[float, float, float]]
) -> None:
    path = tmp_path_factory.mktemp("tum") / "t.tum"
    stamps = [1_700_000_000_123_456_789 + i * 33_333_333 for i in range(len(values))]
    traj = Trajectory.from_poses2d(stamps, [Pose2D(*v) for v in values])
    write_tum(path, traj)
    back = read_tum(path)
    assert back.stamps_ns.tolist() == stamps
    np.testing.assert_allclose(back.rows, traj.rows, atol=1e-6)
    for p, q in zip(back.poses2d(), [Pose2D(*v) for v in values], strict=True):
        assert p.distance_to(q) < 1e-5 and abs(math.remainder(p.yaw - q.yaw, math.tau)) < 1e-5


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("0 1 2 3 0 0 0\n", "8 columns"),
        ("0 1 2 3 0 0 0 x\n", "qw"),
        ("0 nan 0 0 0 0 0 1\n", "tx"),
        ("0 0 0 0 0 0 0 2\n", "quaternion norm"),
        ("1 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n", "does not increase"),
        ("17200000000 0 0 0 0 0 0 1\n", r":2: timestamp: 17200000000 s does not fit int64"),
        ("-1e300 0 0 0 0 0 0 1\n", "timestamp: -1e300 s does not fit int64"),
    ],
)
def test_bad_lines_name_file_and_line(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "bad.tum"
    path.write_text("# header\n" + text)
    with pytest.raises(InputError, match=match) as info:
        read_tum(path)
    assert "bad.tum:" in str(info.value)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="cannot read"):
        read_tum(tmp_path / "nope.tum")


def test_negative_stamp_rejected(tmp_path: Path) -> None:
    with pytest.raises(InputError):
        write_tum(tmp_path / "n.tum", Trajectory.from_poses2d([-5], [Pose2D(0, 0, 0)]))
