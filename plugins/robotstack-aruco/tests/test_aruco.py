"""The ArUco plugin: marker map parsing, pose from rendered markers, LOST when unsure, loading
through the entry point, and isolation of a failing instance."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray
from robotstack_aruco.localizer import R_BASE_OPTICAL, ArucoLocalizer
from robotstack_aruco.markers import MarkerMap, load_marker_map

from robotstack.clock import ManualClock
from robotstack.errors import InputError
from robotstack.estimate import Status
from robotstack.localizer_contract import (
    STEREO_FRAME,
    LocalizerContext,
    LocalizerKind,
    LocalizerSpec,
)
from robotstack.localizers.isolation import IsolatedLocalizer
from robotstack.plugins import PluginManager
from robotstack.stereo import StereoCalibration, StereoFrame

CALIB = StereoCalibration(
    width=672, height=376, fx=350.0, fy=350.0, cx=336.0, cy=188.0, baseline_m=0.12
)
MARKERS = """
version = 1
dictionary = "DICT_4X4_50"
[[marker]]
id = 3
size_m = 0.4
x = 5.0
y = 0.6
z = 1.0
yaw = 3.14159265
[[marker]]
id = 7
size_m = 0.4
x = 5.0
y = -0.7
z = 1.2
yaw = 3.14159265
"""


def _mount(height_m: float = 1.0) -> NDArray[np.float64]:
    mount = np.eye(4)
    mount[:3, :3] = R_BASE_OPTICAL
    mount[2, 3] = height_m
    return mount


def _render(marker_map: MarkerMap, T_map_base: NDArray[np.float64], ids: list[int]) -> StereoFrame:
    """Paint the markers (with their white quiet zone) where a pinhole camera would see them."""
    image = np.full((CALIB.height, CALIB.width), 90, np.uint8)
    T_cam_map = np.linalg.inv(T_map_base @ _mount())
    dictionary = marker_map.aruco_dictionary()
    for marker_id in ids:
        marker = marker_map.markers[marker_id]
        side = 240
        tile = np.full((side, side), 255, np.uint8)
        tile[40:200, 40:200] = cv2.aruco.generateImageMarker(dictionary, marker_id, 160)
        # the quiet zone extends the square by 40/160 of its side on each edge
        scale = 1.5
        corners = marker.corners_map()
        centre = corners.mean(axis=0)
        outer = centre + (corners - centre) * scale
        cam = outer @ T_cam_map[:3, :3].T + T_cam_map[:3, 3]
        pix = (cam @ CALIB.K.T)[:, :2] / cam[:, 2:3]
        src = np.float32([[0, 0], [side, 0], [side, side], [0, side]])
        H = cv2.getPerspectiveTransform(src, pix.astype(np.float32))
        warped = cv2.warpPerspective(tile, H, (CALIB.width, CALIB.height), flags=cv2.INTER_AREA)
        mask = cv2.warpPerspective(np.ones_like(tile), H, (CALIB.width, CALIB.height))
        image[mask > 0] = warped[mask > 0]
    return StereoFrame(
        stamp_ns=1_000, left=image, right=image.copy(), calibration=CALIB, sequence=0
    )


def _base(x: float, y: float, yaw: float) -> NDArray[np.float64]:
    T = np.eye(4)
    T[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    T[:2, 3] = (x, y)
    return T


@pytest.fixture
def marker_file(tmp_path: Path) -> Path:
    path = tmp_path / "markers.toml"
    path.write_text(MARKERS)
    return path


def _localizer(marker_file: Path) -> ArucoLocalizer:
    spec = LocalizerSpec(
        name="aruco1", plugin="aruco", options={"markers": str(marker_file), "frame": "map"}
    )
    return ArucoLocalizer(
        spec, LocalizerContext(clock=ManualClock(), resources={"camera_mount": _mount()})
    )


@pytest.mark.parametrize(("x", "y", "yaw"), [(0.0, 0.0, 0.0), (1.5, 0.3, 0.15), (2.0, -0.4, -0.2)])
def test_pose_from_two_markers(marker_file: Path, x: float, y: float, yaw: float) -> None:
    loc = _localizer(marker_file)
    frame = _render(loc.marker_map, _base(x, y, yaw), [3, 7])
    est = loc.update(frame.stamp_ns, {STEREO_FRAME: frame})
    assert est.status is Status.OK, est.error
    assert est.pose is not None and est.frame == "map" and est.quality == 2.0
    assert math.hypot(est.pose.x - x, est.pose.y - y) < 0.05
    assert abs(est.pose.yaw - yaw) < math.radians(1.0)


def test_no_marker_and_unknown_input_are_lost(marker_file: Path) -> None:
    loc = _localizer(marker_file)
    blank = _render(loc.marker_map, _base(0, 0, 0), [])
    assert loc.update(1, {STEREO_FRAME: blank}).status is Status.LOST
    assert loc.update(1, {}).status is Status.LOST


def test_marker_map_errors_name_file_and_field(tmp_path: Path) -> None:
    path = tmp_path / "m.toml"
    path.write_text(
        MARKERS.replace("size_m = 0.4\nx = 5.0\ny = -0.7", "size_m = -1\nx = 5.0\ny = -0.7")
    )
    with pytest.raises(InputError, match=r"m\.toml: marker\[1\]: size_m"):
        load_marker_map(path)
    path.write_text(MARKERS.replace("version = 1", "version = 9"))
    with pytest.raises(InputError, match="version"):
        load_marker_map(path)
    path.write_text(MARKERS.replace("id = 7", "id = 3"))
    with pytest.raises(InputError, match="appears twice"):
        load_marker_map(path)
    for entry, message in (
        ("id = 7\nsize_m = 0", "size_m: must be > 0, got 0"),
        ("id = 7\nsize_m = inf", "size_m: must be finite"),
        ('id = 7\nsize_m = "a"', "size_m: must be a number"),
        ("id = -7\nsize_m = 0.4", "id: must be >= 0, got -7"),
    ):
        path.write_text(MARKERS.replace("id = 7\nsize_m = 0.4", entry))
        with pytest.raises(InputError, match=rf"m\.toml: marker\[1\]: {message}"):
            load_marker_map(path)


def test_entry_point_registers_and_failures_are_isolated(marker_file: Path) -> None:
    manager = PluginManager(environ={"ROBOTSTACK_LOAD_PLUGINS": "aruco"}, builtins={})
    plugin = manager.localizer_plugins()["aruco"]
    assert plugin.kind is LocalizerKind.MAP and plugin.distribution == "robotstack-aruco"
    loc = manager.create_localizer(
        LocalizerSpec(name="m", plugin="aruco", options={"markers": str(marker_file)}),
        LocalizerContext(clock=ManualClock()),
    )
    assert isinstance(loc, ArucoLocalizer)
    isolated = IsolatedLocalizer(loc, kind=plugin.kind, inputs=plugin.inputs)
    est = isolated.update(5, {STEREO_FRAME: "not a frame but a string"})
    assert est.status is Status.LOST and isolated.errors == 0  # handled inside: no marker input
    loc._detector = None  # type: ignore[assignment]  # a broken instance now raises inside update
    frame = _render(loc.marker_map, _base(0, 0, 0), [3])
    est = isolated.update(6, {STEREO_FRAME: frame})
    assert est.status is Status.LOST and isolated.errors == 1 and est.error is not None
