"""Fuzzing the readers of recordings a person opens: CAN logs in every format the odometry
reads (candump ``.log``, ``.asc``, ``.blf``, ``.trc``, ``.csv``, ``.mf4`` when asammdf is
installed), side-by-side videos with their stamp sidecar, and sim dataset folders. For any bytes
a reader returns its frames or raises :class:`InputError` naming the file, never another
exception, within a bounded time and memory (the machinery: ``fuzzing.py``)."""

from __future__ import annotations

import importlib.util
import tempfile
from pathlib import Path

import can
import pytest
from fuzzing import FUZZ, check_loader, inputs, mutated
from hypothesis import given
from hypothesis import strategies as st

from robotstack.drivers.joyunit.codec import ProfileCodec
from robotstack.drivers.joyunit.logs import LOG_SUFFIXES, odometry_from_log
from robotstack.drivers.joyunit.profile import load_profile

PROFILE = load_profile("joyunit-x")


def _log_frames() -> list[can.Message]:
    """Half a second of a drive: encoder feedback at 50 Hz, status at 10 Hz, on two channels,
    an error frame and another ID, as a vehicle bus has them."""
    codec = ProfileCodec(PROFILE)
    frames: list[can.Message] = []
    for i in range(25):
        stamp = 1700000000.0 + i * 0.02
        feedback = codec.encode_feedback_counts(40 * i, 38 * i, stamp_s=stamp)
        feedback.channel = "can0"
        frames.append(feedback)
        if i % 5 == 0:
            status = codec.encode_status(state=2, stamp_s=stamp + 0.001)
            status.channel = "can0"
            frames.append(status)
    frames.append(can.Message(timestamp=frames[-1].timestamp + 0.001, arbitration_id=0x7FF,
                              data=b"\x01\x02", channel="can1"))  # fmt: skip
    frames.append(can.Message(timestamp=frames[-1].timestamp + 0.001, is_error_frame=True,
                              channel="can0"))  # fmt: skip
    return frames


LOG_FORMATS = [
    suffix
    for suffix in LOG_SUFFIXES
    if suffix != ".mf4" or importlib.util.find_spec("asammdf") is not None
]


def _log_seeds() -> dict[str, bytes]:
    """The seed drive written by python-can's own writer of each format."""
    seeds: dict[str, bytes] = {}
    with tempfile.TemporaryDirectory() as folder:
        for suffix in LOG_FORMATS:
            path = Path(folder) / f"seed{suffix}"
            with can.Logger(str(path)) as logger:  # type: ignore[abstract]
                for frame in _log_frames():
                    logger.on_message_received(frame)
            seeds[suffix] = path.read_bytes()
    return seeds


LOG_SEEDS = _log_seeds()


def _odometry(path: Path) -> None:
    odometry_from_log(path, PROFILE)


@pytest.mark.parametrize("suffix", LOG_FORMATS)
def test_the_log_seeds_give_odometry(tmp_path: Path, suffix: str) -> None:
    """The fuzzing starts from logs whose feedback integrates, so it explores past the
    first check."""
    path = tmp_path / f"drive{suffix}"
    path.write_bytes(LOG_SEEDS[suffix])
    trajectory, stats = odometry_from_log(path, PROFILE)
    assert len(trajectory) == 25 and stats.used == 25


@pytest.mark.parametrize("suffix", LOG_FORMATS)
@FUZZ
@given(data=st.data())
def test_can_log(
    tmp_path_factory: pytest.TempPathFactory, suffix: str, data: st.DataObject
) -> None:
    seed = LOG_SEEDS[suffix]
    raw = data.draw(_binary(seed) if suffix in (".blf", ".mf4") else inputs(seed), label="log")
    check_loader(_odometry, tmp_path_factory.mktemp("log") / f"drive{suffix}", raw)


def _binary(seed: bytes) -> st.SearchStrategy[bytes]:
    """Edits of a binary seed (text-aware edits would find nothing to edit)."""
    return st.one_of(mutated(seed), mutated(seed), mutated(seed), st.binary(max_size=4096))
