from __future__ import annotations

import numpy as np
import pytest

from robotstack.errors import InputError
from robotstack.estimate import PoseEstimate, Status
from robotstack.geometry import Pose2D


def test_ok_needs_pose() -> None:
    with pytest.raises(InputError, match="needs a pose"):
        PoseEstimate(0, "map1", "map1", Status.OK)


def test_lost_carries_error() -> None:
    est = PoseEstimate.lost(5, "map1", "map1", "boom")
    assert not est.ok and est.error == "boom" and est.pose is None


def test_covariance_checked() -> None:
    with pytest.raises(InputError, match="covariance"):
        PoseEstimate(0, "a", "odom", Status.OK, Pose2D(0, 0, 0), covariance=np.eye(2))
    with pytest.raises(InputError, match="covariance"):
        PoseEstimate(0, "a", "odom", Status.OK, Pose2D(0, 0, 0), covariance=np.full((3, 3), np.nan))


def test_quality_and_names_checked() -> None:
    with pytest.raises(InputError):
        PoseEstimate(0, "a", "odom", Status.OK, Pose2D(0, 0, 0), quality=float("nan"))
    with pytest.raises(InputError):
        PoseEstimate(0, "", "odom", Status.LOST)
    with pytest.raises(InputError):
        PoseEstimate(0, "a", "", Status.LOST)
