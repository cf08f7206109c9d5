"""Reference line: arc length, forward-window projection, route files."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from robotstack.control.reference_line import ReferenceLine, read_route
from robotstack.errors import InputError
from robotstack.geometry import Pose2D
from robotstack.tum import Trajectory, write_tum


def l_shape() -> ReferenceLine:
    """(0,0) → (2,0) → (2,2): 4 m, a left turn at s = 2."""
    return ReferenceLine.from_points([[0, 0], [1, 0], [2, 0], [2, 1], [2, 2]])


def square_loop(side_m: float = 4.0, step_m: float = 0.5) -> ReferenceLine:
    """A closed square loop from the origin, counter-clockwise, ending back at the origin."""
    n = int(side_m / step_m)
    pts: list[tuple[float, float]] = []
    corners = [(0.0, 0.0), (side_m, 0.0), (side_m, side_m), (0.0, side_m), (0.0, 0.0)]
    for (x0, y0), (x1, y1) in itertools.pairwise(corners):
        pts.extend((x0 + (x1 - x0) * i / n, y0 + (y1 - y0) * i / n) for i in range(n))
    pts.append((0.0, 0.0))
    return ReferenceLine.from_points(pts)


def test_arc_length_and_lookup() -> None:
    line = l_shape()
    assert line.length_m == pytest.approx(4.0)
    assert list(line.arc_m) == pytest.approx([0, 1, 2, 3, 4])
    assert line.point_at(2.5) == pytest.approx((2.0, 0.5))
    assert line.point_at(-1.0) == pytest.approx((0.0, 0.0))
    assert line.point_at(99.0) == pytest.approx((2.0, 2.0))
    assert line.segment_at(2.5) == 2
    assert line.segment_at(4.0) == 3
    assert line.nearest_vertex_at(1.4) == 1
    assert line.nearest_vertex_at(1.6) == 2
    assert line.vertex_at_or_after(1.01) == 2
    assert line.vertex_at_or_after(2.0) == 2
    assert line.vertex_at_or_after(10.0) == 4


def test_tangent_yaws_follow_the_line_and_skip_repeated_points() -> None:
    line = ReferenceLine.from_points([[0, 0], [0, 0], [1, 0], [1, 0], [1, 1], [1, 1]])
    assert list(line.yaws_rad) == pytest.approx(
        [0, 0, math.pi / 2, math.pi / 2, math.pi / 2, math.pi / 2]
    )
    assert line.length_m == pytest.approx(2.0)


def test_given_yaws_are_wrapped() -> None:
    line = ReferenceLine.from_points([[0, 0], [1, 0]], [3 * math.pi, -0.5])
    assert list(line.yaws_rad) == pytest.approx([math.pi, -0.5])


def test_projection_signs_cross_track_left_positive() -> None:
    line = l_shape()
    left = line.project(0.5, 0.3, from_s_m=0.0, window_m=10.0)
    right = line.project(0.5, -0.3, from_s_m=0.0, window_m=10.0)
    assert left.s_m == pytest.approx(0.5)
    assert left.cross_track_m == pytest.approx(0.3)
    assert right.cross_track_m == pytest.approx(-0.3)
    # On the second leg (heading +y), left of the line is -x.
    assert line.project(1.8, 1.5, from_s_m=0.0, window_m=10.0).cross_track_m == pytest.approx(0.2)


def test_projection_never_goes_behind_the_search_start() -> None:
    line = l_shape()
    proj = line.project(0.2, 0.0, from_s_m=1.5, window_m=1.0)
    assert proj.s_m == pytest.approx(1.5)
    assert proj.distance_m == pytest.approx(1.3)


def test_projection_only_searches_the_window() -> None:
    line = l_shape()
    # The point is nearest to s = 3.5, but the window from 0 ends at s = 1.
    proj = line.project(2.0, 1.5, from_s_m=0.0, window_m=1.0)
    assert proj.s_m == pytest.approx(1.0)


def test_loop_projection_does_not_snap_back_to_the_start() -> None:
    line = square_loop()
    near_end = line.length_m - 0.3
    proj = line.project(0.05, 0.0, from_s_m=near_end, window_m=2.0)
    assert proj.s_m > near_end
    # Searched from the start instead, the same point projects at the start.
    assert line.project(0.05, 0.0, from_s_m=0.0, window_m=2.0).s_m == pytest.approx(0.05)


def test_beyond_end_measures_overshoot() -> None:
    line = l_shape()
    assert line.project(2.0, 2.4, from_s_m=3.5, window_m=2.0).beyond_end_m == pytest.approx(0.4)
    assert line.project(2.0, 1.9, from_s_m=3.5, window_m=2.0).beyond_end_m == 0.0


@pytest.mark.parametrize(
    ("points", "message"),
    [
        ([[0, 0]], "at least 2"),
        ([[0, 0, 0, 0]], r"\(N, 2\) or \(N, 3\)"),
        ([[0, 0], [1, math.nan]], "point 1 is not finite"),
        ([[1, 1], [1, 1]], "zero length"),
    ],
)
def test_bad_points_are_rejected(points: list[list[float]], message: str) -> None:
    with pytest.raises(InputError, match=message):
        ReferenceLine.from_points(points, source="test-line")


def test_bad_yaws_are_rejected() -> None:
    with pytest.raises(InputError, match="2 yaws for 3 points"):
        ReferenceLine.from_points([[0, 0], [1, 0], [2, 0]], [0.0, 0.0])
    with pytest.raises(InputError, match="yaw 1 is not finite"):
        ReferenceLine.from_points([[0, 0], [1, 0]], [0.0, math.inf])


def test_csv_route_with_header_and_yaw(tmp_path: Path) -> None:
    path = tmp_path / "route.csv"
    path.write_text("# a route\nx,y,yaw\n0,0,0\n\n1.5, 0, 0.1\n3,1,1.0\n")
    line = read_route(path)
    assert len(line) == 3
    assert line.points_m[1] == pytest.approx([1.5, 0.0])
    assert list(line.yaws_rad) == pytest.approx([0.0, 0.1, 1.0])
    assert line.source == str(path)


def test_csv_route_without_header_takes_tangent_yaws(tmp_path: Path) -> None:
    path = tmp_path / "route.csv"
    path.write_text("0,0\n0,1\n0,2\n")
    line = read_route(path)
    assert list(line.yaws_rad) == pytest.approx([math.pi / 2] * 3)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("x,y\n0,0\n1,zero\n", r"route.csv:3: y: not a number: 'zero'"),
        ("0,0\n1,0,0,0\n", r"route.csv:2: expected 2 or 3 columns"),
        ("0,0\n1,0,0.5\n", r"route.csv:2: expected 2 columns like the rows before"),
        ("x,y,yaw\n0,0\n", r"route.csv:2: expected 3 columns"),
        ("0,0\n1,nan\n", r"route.csv:2: y: not finite"),
        ("# only a comment\n", r"route.csv: route has no points"),
        ("0,0\n", r"route.csv: a line needs at least 2 points"),
    ],
)
def test_csv_route_errors_name_file_line_and_column(
    tmp_path: Path, text: str, message: str
) -> None:
    path = tmp_path / "route.csv"
    path.write_text(text)
    with pytest.raises(InputError, match=message):
        read_route(path)


def test_route_file_unreadable(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"missing\.csv: cannot read route"):
        read_route(tmp_path / "missing.csv")
    binary = tmp_path / "binary.csv"
    binary.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(InputError, match=r"binary\.csv: route is not UTF-8"):
        read_route(binary)


def test_tum_route_keeps_pose_yaws(tmp_path: Path) -> None:
    poses = [Pose2D(0, 0, 0.0), Pose2D(1, 0, 0.2), Pose2D(2, 0.5, 0.7)]
    path = tmp_path / "keyframes.tum"
    write_tum(path, Trajectory.from_poses2d([1, 2, 3], poses))
    line = read_route(path)
    assert line.points_m == pytest.approx(np.array([[0, 0], [1, 0], [2, 0.5]]))
    assert list(line.yaws_rad) == pytest.approx([0.0, 0.2, 0.7])


def test_tum_route_errors_name_the_line(tmp_path: Path) -> None:
    path = tmp_path / "keyframes.txt"
    path.write_text("0 0 0 0 0 0 0 1\n1 1 0 0 0 0\n")
    with pytest.raises(InputError, match=r"keyframes.txt:2: expected 8 columns"):
        read_route(path)
