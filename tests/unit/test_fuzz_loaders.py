"""Fuzzing the loaders: for any bytes, a loader returns a result or raises :class:`InputError`
naming the file, never another exception, within a bounded time (the examples' deadline) and
memory (the peak that :mod:`tracemalloc` sees, which counts NumPy's buffers too).

The inputs are valid files with random edits (flipped, deleted, inserted or repeated bytes, a
field replaced by a hostile token such as ``nan`` or a huge number) and plain random bytes. The
runs are derandomized with bounded example counts, so the suite is reproducible and quick; raise
``FUZZ_EXAMPLES`` for a longer hunt."""

from __future__ import annotations

import contextlib
import io
import math
import os
import re
import tracemalloc
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robotstack.drivers.zed2.modes import MODES
from robotstack.drivers.zed2.zed_conf import ZedFactoryCalibration
from robotstack.errors import InputError
from robotstack.kitti import read_kitti_projections
from robotstack.localizers.visual.mapfile import load_map, save_map
from robotstack.runtime.robot_config import load_robot_config
from robotstack.tum import read_tum

PROJECT_ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "40"))
#: Peak Python + NumPy allocation one load may make (bytes); the seeds need a few MB.
MEMORY_LIMIT = 64 * 1024 * 1024
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=3000,  # ms per example
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

#: Tokens that break parsers: non-finite and huge numbers, signs, TOML/INI syntax, control bytes.
HOSTILE = [
    b"nan", b"inf", b"-inf", b"-1", b"0", b"1e400", b"1e6", b"99999999999999999999999", b"-0",
    b"\x00", b"\xff\xfe", b"\n", b"\r", b"=", b"[", b"]", b":", b'"', b"'''", b"{", b"#",
    b"[[localizer]]", b"[STEREO]", b"P0:", b"\xef\xbb\xbf", b"1" * 400,
]  # fmt: skip


@st.composite
def mutated(draw: st.DrawFn, seed: bytes) -> bytes:
    """``seed`` with a few random edits, anywhere in it (uniformly: Hypothesis' own integers
    favour small values, which would edit mostly the first bytes)."""
    data = bytearray(seed)
    where = draw(st.randoms(use_true_random=False))
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["flip", "delete", "insert", "token", "repeat", "truncate"]))
        at = where.randrange(max(len(data), 1))
        if kind == "flip" and data:
            data[at] ^= 1 << draw(st.integers(0, 7))
        elif kind == "delete":
            del data[at : at + draw(st.integers(1, 64))]
        elif kind == "insert":
            data[at:at] = draw(st.binary(min_size=1, max_size=16))
        elif kind == "token":
            data[at : at + draw(st.integers(0, 8))] = draw(st.sampled_from(HOSTILE))
        elif kind == "repeat":
            data[at:at] = data[at : at + draw(st.integers(1, 256))]
        else:
            del data[at:]
    return bytes(data)


#: Right-hand sides that are valid TOML (and INI) but hostile values: wrong types, non-finite,
#: huge, negative, empty.
HOSTILE_LITERALS = [
    "nan", "inf", "-inf", "-1", "0", "1e400", "1e308", "99999999999999999999", "-0.0", "true",
    '""', '"x"', "[]", "[1, 2]", "{}", '{ x = 1 }', '"../../../etc/passwd"', '"nan"', "1979-05-27",
]  # fmt: skip
_ASSIGNMENT = re.compile(rb"^([ \t]*[\w.\-\"]+[ \t]*=[ \t]*)(.*)$", re.MULTILINE)


@st.composite
def edited_values(draw: st.DrawFn, seed: bytes) -> bytes:
    """``seed`` (TOML or INI) with the values of a few ``key = value`` lines replaced by
    :data:`HOSTILE_LITERALS`: the file still parses, so the edits reach the loader's checks."""
    matches = list(_ASSIGNMENT.finditer(seed))
    where = draw(st.randoms(use_true_random=False))
    chosen = sorted(where.sample(matches, min(len(matches), draw(st.integers(1, 3)))),
                    key=lambda m: m.start(), reverse=True)  # fmt: skip
    data = seed
    for match in chosen:
        literal = draw(st.sampled_from(HOSTILE_LITERALS)).encode()
        data = data[: match.start(2)] + literal + data[match.end(2) :]
    return data


def inputs(seed: bytes) -> st.SearchStrategy[bytes]:
    """Edited seeds (bytes, or values of ``key = value`` lines), mostly, and random bytes."""
    return st.one_of(
        mutated(seed), mutated(seed), edited_values(seed), edited_values(seed),
        st.binary(max_size=4096),
    )  # fmt: skip


def check_loader(load: Callable[[Path], Any], path: Path, data: bytes) -> None:
    """``load(path)`` on ``data``: a result, or an InputError that names ``path``; bounded."""
    path.write_bytes(data)
    tracemalloc.start()
    try:
        load(path)
    except InputError as exc:
        assert str(path) in str(exc), f"error does not name the file: {exc}"
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert peak < MEMORY_LIMIT, f"a {len(data)}-byte file took {peak / 2**20:.0f} MiB"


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


ZED_SEED = b"""[LEFT_CAM_VGA]
fx=266.5
fy=266.6
cx=338.0
cy=189.0
k1=-0.0421
k2=0.0113
p1=0.0006
p2=-0.0004
k3=-0.0049

[RIGHT_CAM_VGA]
fx=266.9
fy=266.9
cx=337.2
cy=189.4
k1=-0.0419
k2=0.0111
p1=0.0005
p2=-0.0003
k3=-0.0048

[STEREO]
Baseline=119.9
TY=0.42
TZ=-0.61
CV_VGA=0.0087
RX_VGA=0.0021
RZ_VGA=-0.0013
"""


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


@pytest.mark.parametrize(
    ("seed", "load", "name"),
    [
        (TUM_SEED, read_tum, "x.tum"),
        (KITTI_SEED, read_kitti_projections, "calib.txt"),
        (ZED_SEED, _zed_rectifiers, "SN42.conf"),
        (ROBOT_SEED, lambda p: load_robot_config(p, environ={}), "robot.toml"),
        (MAP_STORED, load_map, "x.map"),
    ],
)
def test_the_seeds_load(
    tmp_path: Path, seed: bytes, load: Callable[[Path], Any], name: str
) -> None:
    """The fuzzing starts from files that load, so it explores past the first check."""
    path = tmp_path / name
    path.write_bytes(seed)
    load(path)
