"""Fuzzing the loaders of files a person writes or is given: TUM, KITTI calibration, ZED
``.conf``, robot config, map file, CAN profile + DBC, sim world. For any bytes a loader returns a
result or raises :class:`InputError` naming the file, never another exception, within a bounded
time and memory (the machinery: ``fuzzing.py``; recordings: ``test_fuzz_recordings.py``)."""

from __future__ import annotations

import contextlib
import io
import math
import os
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fuzzing import FUZZ, PROJECT_ROOT, ZED_SEED, check_loader, inputs, mutated
from hypothesis import given
from hypothesis import strategies as st

from robotstack.drivers.joyunit.codec import ProfileCodec
from robotstack.drivers.joyunit.profile import PROFILES_DIR, load_profile
from robotstack.drivers.zed2.modes import MODES
from robotstack.drivers.zed2.zed_conf import ZedFactoryCalibration
from robotstack.kitti import read_kitti_projections
from robotstack.localizers.visual.mapfile import load_map, save_map
from robotstack.runtime.robot_config import load_robot_config
from robotstack.sim.world import MAX_WORLD_TEXELS, World, load_world
from robotstack.tum import read_tum

TUM_SEED = b"""# timestamp tx ty tz qx qy qz qw
1700000000.000000000 0.0 0.0 0.0 0 0 0 1
1700000000.100000000 0.1 0.0 0.0 0 0 0.0499792 0.9987503
1700000000.200000000 0.2 0.01 0.0 0 0 0.0998334 0.9950042
"""


@FUZZ
@given(data=inputs(TUM_SEED))
def test_tum(tmp_path_factory: pytest.TempPathFactory, data: bytes) -> None:
    check_loader(read_tum, tmp_path_factory.mktemp("tum") / "x.tum", data)


KITTI_SEED = b"""P0: 718.856 0 607.1928 0 0 718.856 185.2157 0 0 0 1 0
P1: 718.856 0 607.1928 -386.1448 0 718.856 185.2157 0 0 0 1 0
P2: 718.856 0 607.1928 45.38225 0 718.856 185.2157 -0.1130887 0 0 1 0.003779761
Tr: 0.0004276802 -0.9999672 -0.008084491 -0.01198459 -0.007210626 0.008081198 -0.9999413 -0.05403984 0.9999738 0.0004859485 -0.007206933 -0.2921968
"""  # noqa: E501


@FUZZ
@given(data=inputs(KITTI_SEED))
def test_kitti_calib(tmp_path_factory: pytest.TempPathFactory, data: bytes) -> None:
    check_loader(read_kitti_projections, tmp_path_factory.mktemp("kitti") / "calib.txt", data)


def _zed_rectifiers(path: Path) -> None:
    calibration = ZedFactoryCalibration(path)
    for mode in MODES.values():
        if mode.calib_key in calibration.resolutions():
            calibration.rectifier(mode.eye_size)


@FUZZ
@given(data=inputs(ZED_SEED))
def test_zed_conf(tmp_path_factory: pytest.TempPathFactory, data: bytes) -> None:
    check_loader(_zed_rectifiers, tmp_path_factory.mktemp("zed") / "SN42.conf", data)


ROBOT_SEED = (PROJECT_ROOT / "configs" / "sim.toml").read_bytes()


@FUZZ
@given(data=inputs(ROBOT_SEED))
def test_robot_config(tmp_path_factory: pytest.TempPathFactory, data: bytes) -> None:
    path = tmp_path_factory.mktemp("robot") / "robot.toml"
    check_loader(lambda p: load_robot_config(p, environ={}), path, data)


def _map_seeds() -> tuple[bytes, bytes]:
    """A small map file as written (compressed) and the same archive stored uncompressed, so
    that edits reach the arrays' headers and data, not only the compressed stream."""
    from visual.posed_scene import corridor_map

    buffer = io.BytesIO()
    path = Path(os.environ.get("TMPDIR", "/tmp")) / f"fuzz-seed-{os.getpid()}.map"
    try:
        save_map(corridor_map(seed=3, end_m=2.0)[0], path)
        written = path.read_bytes()
    finally:
        path.unlink(missing_ok=True)
    with (
        zipfile.ZipFile(io.BytesIO(written)) as src,
        zipfile.ZipFile(buffer, "w", zipfile.ZIP_STORED) as dst,
    ):
        for item in src.infolist():
            dst.writestr(item.filename, src.read(item.filename))
    return written, buffer.getvalue()


MAP_COMPRESSED, MAP_STORED = _map_seeds()
with np.load(io.BytesIO(MAP_STORED), allow_pickle=False) as _npz:
    MAP_ARRAYS = {name: _npz[name] for name in _npz.files}

#: Values that break index arithmetic, ranges and finiteness checks.
HOSTILE_VALUES = [math.nan, math.inf, -1, 0, 2**31 - 1, -(2**31), 2**62, 1e300, -1e-300]


@st.composite
def edited_map(draw: st.DrawFn) -> bytes:
    """The seed map's arrays with a few edited (a value, rows, dtype, shape, or dropped) and
    saved again: a well-formed archive, so the edits reach the map's own checks."""
    arrays = dict(MAP_ARRAYS)
    where = draw(st.randoms(use_true_random=False))
    for _ in range(draw(st.integers(1, 3))):
        name = draw(st.sampled_from(sorted(arrays)))
        array = arrays[name]
        kind = draw(st.sampled_from(["value", "rows", "dtype", "shape", "scalar", "drop"]))
        if kind == "value" and array.size and array.dtype.kind in "fiub":
            edited = array.copy()
            with np.errstate(all="ignore"):
                value = np.array(draw(st.sampled_from(HOSTILE_VALUES))).astype(array.dtype)
            edited.flat[where.randrange(array.size)] = value
            arrays[name] = edited
        elif kind == "rows" and array.ndim:
            cut = where.randrange(len(array) + 1)
            arrays[name] = array[:cut] if draw(st.booleans()) else np.concatenate([array] * 2)
        elif kind == "dtype":
            dtype = draw(st.sampled_from(["float32", "int64", "int8", "uint8", "bool", "U3"]))
            with np.errstate(all="ignore"), contextlib.suppress(ValueError):  # text to number
                arrays[name] = array.astype(dtype)
        elif kind == "shape":
            arrays[name] = array.reshape(-1) if array.ndim != 1 else array[:, None]
        elif kind == "scalar":
            arrays[name] = np.array(draw(st.sampled_from([*HOSTILE_VALUES, "x", ""])))
        elif kind == "drop":
            del arrays[name]
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


@FUZZ
@given(data=st.one_of(edited_map(), edited_map(), inputs(MAP_STORED), mutated(MAP_COMPRESSED)))
def test_map_file(tmp_path_factory: pytest.TempPathFactory, data: bytes) -> None:
    check_loader(load_map, tmp_path_factory.mktemp("map") / "x.map", data)


def _profile_seeds() -> list[tuple[bytes, str, bytes]]:
    """Every shipped profile and the vehicle example: (TOML, DBC name, DBC)."""
    seeds = []
    for toml in [*sorted(PROFILES_DIR.glob("*.toml")),
                 PROJECT_ROOT / "docs" / "examples" / "car-wheelspeeds.toml"]:  # fmt: skip
        dbc = load_profile(toml).dbc_path
        seeds.append((toml.read_bytes(), dbc.name, dbc.read_bytes()))
    return seeds


PROFILE_SEEDS = _profile_seeds()


def _use_profile(path: Path) -> None:
    """Load a profile and build what a drive or a log replay builds from it first: the codec,
    and for a control profile a stop command."""
    profile = load_profile(path)
    codec = ProfileCodec(profile)
    if profile.control is not None:
        codec.encode_command(0.0, 0.0, enable=False, counter=0)


@st.composite
def profile_files(draw: st.DrawFn) -> tuple[bytes, str, bytes, bool]:
    """A seed profile with its TOML or its DBC edited: (TOML, DBC name, DBC, DBC edited)."""
    toml, dbc_name, dbc = draw(st.sampled_from(PROFILE_SEEDS))
    if draw(st.booleans()):
        return draw(inputs(toml)), dbc_name, dbc, False
    return toml, dbc_name, draw(inputs(dbc)), True


@FUZZ
@given(files=profile_files())
def test_profile_and_dbc(
    tmp_path_factory: pytest.TempPathFactory, files: tuple[bytes, str, bytes, bool]
) -> None:
    """An error names the profile or its DBC (which it may name by its path in the profile)."""
    toml, dbc_name, dbc, dbc_edited = files
    folder = tmp_path_factory.mktemp("profile")
    profile, dbc_path = folder / "profile.toml", folder / dbc_name
    if dbc_edited:
        profile.write_bytes(toml)
        check_loader(lambda _: _use_profile(profile), dbc_path, dbc, names=[profile])
    else:
        dbc_path.write_bytes(dbc)
        check_loader(_use_profile, profile, toml, names=[dbc_path])


WORLD_SEED = load_world("office").source
WORLD_SEED_BYTES = Path(WORLD_SEED).read_bytes()


def _load_world(path: Path) -> World:
    """The world loader on a file; what it accepts the renderer can hold (its texture budget)."""
    world = load_world(str(path))
    texels = sum(s.width_m * s.height_m * s.px_per_m**2 for s in world.surfaces)
    assert texels <= MAX_WORLD_TEXELS
    return world


@FUZZ
@given(data=inputs(WORLD_SEED_BYTES))
def test_sim_world(tmp_path_factory: pytest.TempPathFactory, data: bytes) -> None:
    check_loader(_load_world, tmp_path_factory.mktemp("world") / "world.toml", data)


@pytest.mark.parametrize(
    ("seed", "load", "name"),
    [
        (TUM_SEED, read_tum, "x.tum"),
        (KITTI_SEED, read_kitti_projections, "calib.txt"),
        (ZED_SEED, _zed_rectifiers, "SN42.conf"),
        (ROBOT_SEED, lambda p: load_robot_config(p, environ={}), "robot.toml"),
        (MAP_STORED, load_map, "x.map"),
        (WORLD_SEED_BYTES, _load_world, "world.toml"),
    ],
)
def test_the_seeds_load(
    tmp_path: Path, seed: bytes, load: Callable[[Path], Any], name: str
) -> None:
    """The fuzzing starts from files that load, so it explores past the first check."""
    path = tmp_path / name
    path.write_bytes(seed)
    load(path)


@pytest.mark.parametrize("seed", PROFILE_SEEDS, ids=lambda seed: seed[1])
def test_the_profile_seeds_load(tmp_path: Path, seed: tuple[bytes, str, bytes]) -> None:
    toml, dbc_name, dbc = seed
    (tmp_path / dbc_name).write_bytes(dbc)
    (tmp_path / "profile.toml").write_bytes(toml)
    _use_profile(tmp_path / "profile.toml")
