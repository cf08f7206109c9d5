"""KITTI odometry text files: ``poses.txt`` (ground truth), ``times.txt`` (stamps) and
``calib.txt`` (the rectified projections).

``poses.txt`` has one row-major 3x4 ``[R | t]`` per line: the left camera's pose (optical frame:
x right, y down, z forward) in the first left camera's optical frame, t in metres. ``times.txt``
has one time (s) per line. Lines may carry a ``LABEL:`` prefix (as in ``calib.txt``). Every error
names the file and line.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from robotstack.clock import seconds_to_ns
from robotstack.errors import InputError
from robotstack.textfile import read_text
from robotstack.tum import Trajectory, trajectory_from_matrices

#: KITTI's frame period, used to stamp pose files that come without ``times.txt``.
KITTI_FRAME_PERIOD_NS = 100_000_000


def read_number_rows(path: str | Path, count: int) -> list[tuple[str | None, NDArray[np.float64]]]:
    """Lines of ``count`` finite numbers, each with an optional ``LABEL:`` prefix; blank lines
    are skipped."""
    path = Path(path)
    text = read_text(path)
    rows: list[tuple[str | None, NDArray[np.float64]]] = []
    for number, line in enumerate(text.splitlines(), start=1):
        label, sep, rest = line.partition(":")
        if not sep:
            label, rest = "", line
        if not rest.strip():
            continue
        parts = rest.split()
        where = f"{path}:{number}"
        if len(parts) != count:
            raise InputError(f"expected {count} numbers, got {len(parts)}", source=where)
        try:
            values = np.array([float(p) for p in parts], dtype=np.float64)
        except ValueError:
            raise InputError("not a number", source=where, field=label.strip() or None) from None
        if not np.all(np.isfinite(values)):
            raise InputError("not finite", source=where, field=label.strip() or None)
        rows.append((label.strip() or None, values))
    return rows


def read_kitti_times(path: str | Path) -> NDArray[np.int64]:
    """Stamps (ns) from a ``times.txt`` of seconds, one per line, strictly increasing."""
    stamps = np.array(
        [seconds_to_ns(float(values[0])) for _, values in read_number_rows(path, 1)],
        dtype=np.int64,
    )
    if len(stamps) > 1 and np.any(np.diff(stamps) <= 0):
        line = int(np.argmax(np.diff(stamps) <= 0)) + 2
        raise InputError("times do not strictly increase", source=f"{path}:{line}")
    return stamps


def read_kitti_pose_matrices(path: str | Path) -> NDArray[np.float64]:
    """(N, 4, 4) ``T_world_cam`` of a KITTI pose file; rotations must be orthonormal."""
    rows = read_number_rows(path, 12)
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    for index, (_, values) in enumerate(rows):
        pose = values.reshape(3, 4)
        rotation = pose[:, :3]
        if abs(np.linalg.det(rotation) - 1.0) > 1e-3 or not np.allclose(
            rotation @ rotation.T, np.eye(3), atol=1e-3
        ):
            raise InputError("pose rotation is not orthonormal", source=f"{path}:{index + 1}")
        poses[index, :3, :] = pose
    return poses


def read_kitti_poses(
    path: str | Path,
    stamps_ns: NDArray[np.int64] | None = None,
    *,
    times_path: str | Path | None = None,
    camera_mount: NDArray[np.float64] | None = None,
) -> Trajectory:
    """A KITTI pose file as a :class:`Trajectory`.

    Stamps: ``stamps_ns`` when given, else ``times_path`` or a ``times.txt`` beside the file,
    else frame ``i`` at ``i * 0.1 s``. With ``camera_mount`` (``M = T_base_cam``) the camera poses
    become base_link poses, ``T_world_base = M T_world_cam M⁻¹``, in a world frame that is the
    base_link of the camera's world origin (for a forward camera: x forward, z up).
    """
    path = Path(path)
    poses = read_kitti_pose_matrices(path)
    if camera_mount is not None:
        poses = camera_mount @ poses @ np.linalg.inv(camera_mount)
    if stamps_ns is None:
        times = Path(times_path) if times_path is not None else path.with_name("times.txt")
        if times.is_file():
            stamps_ns = read_kitti_times(times)
        else:
            stamps_ns = np.arange(len(poses), dtype=np.int64) * KITTI_FRAME_PERIOD_NS
    if len(stamps_ns) != len(poses):
        raise InputError(f"{len(poses)} poses for {len(stamps_ns)} stamps", source=str(path))
    return trajectory_from_matrices(np.asarray(stamps_ns, dtype=np.int64), poses)


def read_kitti_projections(path: Path | str) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``P0`` and ``P1`` (3x4, px) from a KITTI ``calib.txt``."""
    path = Path(path)
    rows = [
        (label, values)
        for label, values in read_number_rows(path, 12)
        if label is None or label.startswith("P")
    ]
    labelled = {label: values for label, values in rows if label}
    if labelled:
        missing = [key for key in ("P0", "P1") if key not in labelled]
        if missing:
            raise InputError("projection missing", source=str(path), field=missing[0])
        return labelled["P0"].reshape(3, 4), labelled["P1"].reshape(3, 4)
    if len(rows) < 2:
        raise InputError(f"expected lines P0 and P1, found {len(rows)} line(s)", source=str(path))
    return rows[0][1].reshape(3, 4), rows[1][1].reshape(3, 4)
