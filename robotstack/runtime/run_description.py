"""What a recording says about the run it holds, sent once before the run starts: a
:class:`~robotstack.runtime.records.RunInfoRecord` (robotstack version, the robot config, each
map file with its SHA-256; the config attached as written and as resolved) and a
:class:`~robotstack.runtime.records.SceneRecord` (camera mount, reference line, each map's
keyframes and decimated points) that a viewer draws the run against.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

import robotstack
from robotstack.localizers.visual.mapfile import load_map
from robotstack.runtime.records import MapScene, Record, RunInfoRecord, SceneRecord
from robotstack.runtime.robot_config import RobotConfig

#: At most this many map points of each map go into the scene (evenly strided).
MAX_SCENE_POINTS = 5000
#: The option of a ``[[localizer]]`` that names its map file, and its frame's.
MAP_OPTION = "map"
FRAME_OPTION = "frame"
DEFAULT_MAP_FRAME = "map"


def map_files(cfg: RobotConfig) -> dict[str, Path]:
    """Each map localizer's map file (resolved), by localizer name."""
    return {
        spec.name: spec.path_option(MAP_OPTION)
        for spec in cfg.localizers
        if MAP_OPTION in spec.options
    }


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def run_info(cfg: RobotConfig, log_ns: int) -> RunInfoRecord:
    """The run's description: metadata ``robotstack`` (version, robot name, config source) and
    ``maps`` (``<name>`` → path, ``<name>.sha256``); attachments ``robot-config.json`` (the
    resolved configuration) and, when it came from a file, that file as written."""
    maps: dict[str, str] = {}
    for name, path in map_files(cfg).items():
        maps[name] = str(path)
        maps[f"{name}.sha256"] = _sha256(path)
    resolved = json.dumps(dataclasses.asdict(cfg), default=str, indent=1).encode()
    attachments = {"robot-config.json": ("application/json", resolved)}
    source = Path(cfg.source)
    if source.is_file():
        attachments[source.name] = ("application/toml", source.read_bytes())
    return RunInfoRecord(
        log_ns,
        {
            "robotstack": {
                "version": robotstack.__version__,
                "robot": cfg.name,
                "config": cfg.source,
            },
            "maps": maps,
        },
        attachments,
    )


def _decimated(points: NDArray[np.float64]) -> NDArray[np.float64]:
    stride = max(1, -(-len(points) // MAX_SCENE_POINTS))
    return np.asarray(points[::stride], dtype=np.float64)


def describe(cfg: RobotConfig, reference_line: NDArray[np.float64], log_ns: int) -> list[Record]:
    """Both records of the run's description (:func:`run_info`, :func:`scene`)."""
    return [run_info(cfg, log_ns), scene(cfg, reference_line, log_ns)]


def scene(cfg: RobotConfig, reference_line: NDArray[np.float64], log_ns: int) -> SceneRecord:
    """The run's scene: the configured camera mount (else the first map's stored one), the
    follower's ``reference_line`` ((N, 2) m) and every map's keyframes and points, in the map
    localizers' frame (``map`` when they differ)."""
    frames = {
        str(spec.options.get(FRAME_OPTION, DEFAULT_MAP_FRAME))
        for spec in cfg.localizers
        if MAP_OPTION in spec.options
    }
    maps = {name: load_map(path) for name, path in map_files(cfg).items()}
    mount = cfg.camera.mount
    T_base_cam = (
        mount.T_base_cam()
        if mount is not None
        else next((np.asarray(m.T_base_cam) for m in maps.values()), None)
    )
    return SceneRecord(
        log_ns,
        map_frame=frames.pop() if len(frames) == 1 else DEFAULT_MAP_FRAME,
        T_base_cam=T_base_cam,
        reference_line=np.asarray(reference_line, dtype=np.float64),
        maps={
            name: MapScene(np.asarray(m.kf_T_map_cam), _decimated(m.pt_xyz))
            for name, m in maps.items()
        },
    )
