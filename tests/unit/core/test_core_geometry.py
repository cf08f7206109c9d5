from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from robotstack.errors import InputError
from robotstack.geometry import (
    Pose2D,
    matrices_to_quaternions,
    quaternion_to_yaw,
    quaternions_to_matrices,
    wrap_angle,
    wrap_angles,
    yaw_to_quaternion,
)

finite = st.floats(-1e3, 1e3, allow_nan=False)
angles = st.floats(-50.0, 50.0, allow_nan=False)
poses = st.builds(Pose2D, finite, finite, angles)


@given(angles)
def test_wrap_angle_range_and_equivalence(angle: float) -> None:
    wrapped = wrap_angle(angle)
    assert -math.pi < wrapped <= math.pi
    assert math.isclose(math.cos(wrapped), math.cos(angle), abs_tol=1e-9)
    assert math.isclose(math.sin(wrapped), math.sin(angle), abs_tol=1e-9)


def test_wrap_angle_boundaries() -> None:
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi)
    np.testing.assert_allclose(
        wrap_angles(np.array([-math.pi, 0.0, 4.0])), [math.pi, 0.0, 4.0 - math.tau]
    )


def test_wrap_angle_rejects_nan() -> None:
    with pytest.raises(InputError):
        wrap_angle(float("nan"))


@given(poses, poses)
def test_compose_matches_matrices(a: Pose2D, b: Pose2D) -> None:
    np.testing.assert_allclose((a @ b).as_matrix(), a.as_matrix() @ b.as_matrix(), atol=1e-6)


@given(poses)
def test_inverse_composes_to_identity(p: Pose2D) -> None:
    ident = p @ p.inverse()
    assert abs(ident.x) < 1e-6 and abs(ident.y) < 1e-6 and abs(ident.yaw) < 1e-9


@given(poses, poses)
def test_relative_to_roundtrip(a: Pose2D, b: Pose2D) -> None:
    rel = b.relative_to(a)
    back = a @ rel
    assert back.distance_to(b) < 1e-6
    assert abs(wrap_angle(back.yaw - b.yaw)) < 1e-9


def test_interpolate_takes_short_arc() -> None:
    a = Pose2D(0.0, 0.0, math.radians(170))
    b = Pose2D(2.0, 4.0, math.radians(-170))
    mid = a.interpolate(b, 0.5)
    assert (mid.x, mid.y) == (1.0, 2.0)
    assert abs(mid.yaw) == pytest.approx(math.pi)
    with pytest.raises(InputError):
        a.interpolate(b, 1.5)


@pytest.mark.parametrize("field", ["x", "y", "yaw"])
@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_pose_rejects_non_finite(field: str, bad: float) -> None:
    values = {"x": 0.0, "y": 0.0, "yaw": 0.0, field: bad}
    with pytest.raises(InputError, match=field):
        Pose2D(**values)


@given(angles)
def test_quaternion_roundtrip(yaw: float) -> None:
    assert (
        quaternion_to_yaw(*yaw_to_quaternion(yaw)) == pytest.approx(wrap_angle(yaw), abs=1e-9)
        or abs(abs(wrap_angle(yaw)) - math.pi) < 1e-9
    )


def test_array_conversions_agree_with_the_planar_closed_form() -> None:
    yaws = np.array([0.0, 0.3, -2.0, math.pi])
    quats = np.array([yaw_to_quaternion(float(y)) for y in yaws])
    matrices = quaternions_to_matrices(2.0 * quats)  # normalized first
    for yaw, matrix in zip(yaws, matrices, strict=True):
        np.testing.assert_allclose(matrix[:2, :2], Pose2D(0, 0, float(yaw)).as_matrix()[:2, :2])
    back = matrices_to_quaternions(matrices)
    assert np.all(back[:, 3] >= 0)
    np.testing.assert_allclose(back[:3], quats[:3], atol=1e-12)
    np.testing.assert_allclose(np.abs(back[3]), [0, 0, 1, 0], atol=1e-12)
    with pytest.raises(InputError, match="not a rotation quaternion"):
        quaternions_to_matrices(np.zeros((1, 4)))
