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
import numpy as np
import pytest
from fuzzing import FUZZ, ZED_SEED, check_loader, inputs, mutated
from hypothesis import given
from hypothesis import strategies as st
from numpy.typing import NDArray

from robotstack.clock import ManualClock
from robotstack.datasets.video import Recorder, sidecar_path
from robotstack.drivers.joyunit.codec import ProfileCodec
from robotstack.drivers.joyunit.logs import LOG_SUFFIXES, odometry_from_log
from robotstack.drivers.joyunit.profile import load_profile
from robotstack.geometry import Pose2D
from robotstack.sim.dataset import Dataset, DatasetWriter
from robotstack.sources import open_source
from robotstack.stereo import StereoCalibration, StereoFrame
from robotstack.tum import Trajectory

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


def _side_by_side(count: int) -> list[NDArray[np.uint8]]:
    """Gray VGA side-by-side frames (1344 x 376): a smooth pattern that differs per frame."""
    y, x = np.mgrid[0:376, 0:1344]
    return [((x // 7 + y // 5 + 9 * i) % 256).astype(np.uint8) for i in range(count)]


def _video_seeds() -> dict[str, tuple[bytes, bytes]]:
    """A three-frame recording per codec (the Recorder's own files): (video, sidecar)."""
    seeds: dict[str, tuple[bytes, bytes]] = {}
    with tempfile.TemporaryDirectory() as folder:
        for suffix, codec in ((".mkv", "FFV1"), (".avi", "MJPG")):
            video = Path(folder) / f"run{suffix}"
            recorder = Recorder(video, (1344, 376), 15.0, codec=codec)
            for i, frame in enumerate(_side_by_side(3)):
                recorder.write(frame, sequence=i + 1, stamp_ns=10**9 + i * 66_666_667,
                               original_stamp_ns=5000 + i)  # fmt: skip
            recorder.close()
            seeds[suffix] = (video.read_bytes(), sidecar_path(video).read_bytes())
    return seeds


VIDEO_SEEDS = _video_seeds()


def _replay(spec: str) -> int:
    """Open a source as the CLI does and read it to its end; the frames read."""
    source = open_source(spec, clock=ManualClock())
    frames = 0
    try:
        while source.read() is not None:
            frames += 1
    finally:
        source.close()
    return frames


def _recording(folder: Path, suffix: str, video: bytes, sidecar: bytes) -> Path:
    path = folder / f"run{suffix}"
    path.write_bytes(video)
    sidecar_path(path).write_bytes(sidecar)
    (folder / "run.calib.conf").write_bytes(ZED_SEED)
    return path


@pytest.mark.parametrize("suffix", sorted(VIDEO_SEEDS))
def test_the_video_seeds_replay(tmp_path: Path, suffix: str) -> None:
    assert _replay(f"video:{_recording(tmp_path, suffix, *VIDEO_SEEDS[suffix])}") == 3


@pytest.mark.parametrize("suffix", sorted(VIDEO_SEEDS))
@FUZZ
@given(data=st.data())
def test_video_and_sidecar(
    tmp_path_factory: pytest.TempPathFactory, suffix: str, data: st.DataObject
) -> None:
    """The video or its stamp sidecar edited; an error names the one or the other."""
    video, sidecar = VIDEO_SEEDS[suffix]
    folder = tmp_path_factory.mktemp("video")
    if data.draw(st.booleans(), label="edit the video"):
        path = _recording(folder, suffix, b"", sidecar)
        raw, names = data.draw(_binary(video), label="video"), [sidecar_path(path)]
    else:
        path = sidecar_path(_recording(folder, suffix, video, b""))
        raw, names = data.draw(inputs(sidecar), label="sidecar"), [folder / f"run{suffix}"]
    check_loader(lambda _: _replay(f"video:{folder / f'run{suffix}'}"), path, raw, names=names)


CALIBRATION = StereoCalibration(width=64, height=48, fx=50.0, fy=50.0, cx=32.0, cy=24.0,
                                baseline_m=0.12)  # fmt: skip


def _dataset_seed() -> dict[str, bytes]:
    """A two-frame dataset as DatasetWriter writes it: relative path -> bytes."""
    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder) / "ds"
        writer = DatasetWriter(root, calibration=CALIBRATION)
        y, x = np.mgrid[0:48, 0:64]
        for i in range(2):
            image = ((x * 3 + y * 2 + 40 * i) % 256).astype(np.uint8)
            writer.add_frame(StereoFrame(10**9 * (i + 1), image, image, CALIBRATION, i + 1))
        trajectory = Trajectory.from_poses2d(
            [10**9, 2 * 10**9], [Pose2D(0, 0, 0), Pose2D(0.1, 0, 0)]
        )
        writer.finish(metadata={"world": "office", "condition": 1}, T_base_cam=np.eye(4),
                      trajectories={"groundtruth": trajectory, "odometry": trajectory})  # fmt: skip
        return {str(p.relative_to(root)): p.read_bytes() for p in root.rglob("*") if p.is_file()}


DATASET_SEED = _dataset_seed()


def _read_dataset(folder: Path) -> None:
    """Replay a dataset as ``dataset:DIR`` does and read its trajectories."""
    _replay(f"dataset:{folder}")
    dataset = Dataset(folder)
    dataset.ground_truth()
    dataset.odometry()


def test_the_dataset_seed_replays(tmp_path: Path) -> None:
    for name, content in DATASET_SEED.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_bytes(content)
    assert _replay(f"dataset:{tmp_path}") == 2


@FUZZ
@given(data=st.data())
def test_sim_dataset(tmp_path_factory: pytest.TempPathFactory, data: st.DataObject) -> None:
    """One file of a dataset folder edited; an error names a file of the folder."""
    folder = tmp_path_factory.mktemp("dataset")
    for name, content in DATASET_SEED.items():
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_bytes(content)
    name = data.draw(st.sampled_from(sorted(DATASET_SEED)), label="file")
    seed = DATASET_SEED[name]
    raw = data.draw(_binary(seed) if name.endswith(".png") else inputs(seed), label=name)
    check_loader(lambda _: _read_dataset(folder), folder / name, raw, names=[folder])
