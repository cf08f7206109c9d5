"""The fuzzing machinery of ``test_fuzz_*.py``: for any bytes, a loader returns a result or
raises :class:`InputError` naming the file, never another exception, within a bounded time (the
examples' deadline) and memory (the peak that :mod:`tracemalloc` sees, which counts NumPy's
buffers too).

The inputs are valid files with random edits (flipped, deleted, inserted or repeated bytes, a
field replaced by a hostile token such as ``nan`` or a huge number) and plain random bytes. The
runs are derandomized with bounded example counts, so the suites are reproducible and quick;
raise ``FUZZ_EXAMPLES`` for a longer hunt."""

from __future__ import annotations

import os
import re
import tracemalloc
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from robotstack.errors import InputError

PROJECT_ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "40"))
#: Peak Python + NumPy allocation one load may make (bytes); the seeds need a few MB.
MEMORY_LIMIT = 64 * 1024 * 1024
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=10_000,  # ms per example (generous: the machine running CI may be loaded)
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


#: Numbers that break counts, bit positions, lengths, scales and stamps.
HOSTILE_NUMBERS = [
    b"0", b"-1", b"1", b"7", b"8", b"63", b"64", b"65", b"255", b"65535", b"4294967296",
    b"99999999999999999999", b"1e400", b"1e300", b"nan", b"inf", b"NaN", b"Infinity", b"-0",
    b"0.0", b"1.5", b"",
]  # fmt: skip
_NUMBER = re.compile(rb"(?<![\w.])-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?(?![\w.])")


@st.composite
def _replaced(
    draw: st.DrawFn, seed: bytes, pattern: re.Pattern[bytes], group: int, choices: list[bytes]
) -> bytes:
    """``seed`` with group ``group`` of a few matches of ``pattern`` replaced by ``choices``."""
    matches = list(pattern.finditer(seed))
    where = draw(st.randoms(use_true_random=False))
    chosen = sorted(where.sample(matches, min(len(matches), draw(st.integers(1, 3)))),
                    key=lambda m: m.start(), reverse=True)  # fmt: skip
    data = seed
    for match in chosen:
        data = (
            data[: match.start(group)] + draw(st.sampled_from(choices)) + data[match.end(group) :]
        )
    return data


def edited_values(seed: bytes) -> st.SearchStrategy[bytes]:
    """``seed`` (TOML or INI) with the values of a few ``key = value`` lines replaced by
    :data:`HOSTILE_LITERALS`: the file still parses, so the edits reach the loader's checks."""
    return _replaced(seed, _ASSIGNMENT, 2, [literal.encode() for literal in HOSTILE_LITERALS])


def edited_numbers(seed: bytes) -> st.SearchStrategy[bytes]:
    """``seed`` with a few of its numbers replaced by :data:`HOSTILE_NUMBERS`: formats without
    ``key = value`` lines (a DBC, a CAN log, a CSV) keep their syntax, so the edits reach the
    reader's checks of bit positions, lengths, scales, counts and stamps."""
    return _replaced(seed, _NUMBER, 0, HOSTILE_NUMBERS)


def inputs(seed: bytes) -> st.SearchStrategy[bytes]:
    """Edited seeds (bytes, values of ``key = value`` lines, or numbers), mostly, and random
    bytes."""
    return st.one_of(
        mutated(seed), mutated(seed), edited_values(seed), edited_values(seed),
        edited_numbers(seed), st.binary(max_size=4096),
    )  # fmt: skip


def check_loader(
    load: Callable[[Path], Any], path: Path, data: bytes, *, names: Sequence[Path] = ()
) -> None:
    """``load(path)`` on ``data``: a result, or an InputError that names ``path`` (or one of
    ``names``: the other files of a multi-file input, such as a profile's DBC); bounded."""
    path.write_bytes(data)
    tracemalloc.start()
    try:
        load(path)
    except InputError as exc:
        named = [str(p) for p in (path, *names) if str(p) in str(exc)]
        assert named, f"error does not name the file: {exc}"
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert peak < MEMORY_LIMIT, f"a {len(data)}-byte file took {peak / 2**20:.0f} MiB"


#: A ZED factory calibration (VGA only): the seed of the .conf fuzzing and the calibration of
#: the video recordings.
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
