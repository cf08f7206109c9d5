"""Video files: the live capture path driven from a file OpenCV wrote, recordings round trip."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from robotstack.clock import ManualClock
from robotstack.datasets.video import Recorder, VideoFileSource, read_sidecar
from robotstack.drivers.zed2.capture import CaptureLoop, CaptureSettings, VideoCaptureLike
from robotstack.drivers.zed2.live import LiveStereoSource
from robotstack.drivers.zed2.modes import MODES
from robotstack.drivers.zed2.pipeline import decoder_for
from robotstack.drivers.zed2.zed_conf import ZedFactoryCalibration
from robotstack.errors import InputError
from robotstack.sources import open_source

Pair = tuple[NDArray[np.uint8], NDArray[np.uint8]]
VGA = MODES["VGA"]


def _frames(pair: Pair, count: int) -> list[NDArray[np.uint8]]:
    """Side-by-side frames, each shifted a little so they differ."""
    base = np.hstack(pair)
    return [np.roll(base, i, axis=0) for i in range(count)]


def _write_video(path: Path, frames: list[NDArray[np.uint8]], fourcc: str, color: bool) -> None:
    size = (frames[0].shape[1], frames[0].shape[0])
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*fourcc), 30.0, size, color)
    assert writer.isOpened(), f"this OpenCV cannot write {fourcc}"
    for frame in frames:
        writer.write(cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR) if color else frame)
    writer.release()


def test_live_capture_path_reads_a_side_by_side_file(
    tmp_path: Path, conf_path: Path, vga_pair: Pair
) -> None:
    """The same loop, configure, decode, split and rectify as the camera, on an FFV1 file."""
    frames = _frames(vga_pair, 4)
    video = tmp_path / "sbs.mkv"
    _write_video(video, frames, "FFV1", color=False)
    clock = ManualClock(10**9)

    def factory() -> VideoCaptureLike:
        clock.advance_s(1 / 30)
        return cv2.VideoCapture(str(video))  # type: ignore[return-value]

    rectifier_for = ZedFactoryCalibration(conf_path).rectifier
    loop = CaptureLoop(factory, CaptureSettings(VGA.width, VGA.height, 30), clock=clock)
    source = LiveStereoSource(loop, rectifier_for, clock=clock, synchronous_wait=clock.advance_s)
    rectifier = rectifier_for(VGA.eye_size)
    for index, expected in enumerate(frames):
        clock.advance_s(1 / 30)
        frame = source.read()
        assert frame is not None and frame.sequence == index + 1
        left, right = rectifier.rectify(expected[:, :672], expected[:, 672:])
        np.testing.assert_array_equal(frame.left, left)  # FFV1 is lossless
        np.testing.assert_array_equal(frame.right, right)
    source.close()
    assert loop.status.accepted is not None and loop.status.accepted.width == VGA.width


def test_recording_round_trip_with_sidecar_and_calibration(
    tmp_path: Path, conf_path: Path, vga_pair: Pair
) -> None:
    frames = _frames(vga_pair, 3)
    out = tmp_path / "run.mkv"
    recorder = Recorder(out, (VGA.width, VGA.height), 30)
    stamps = [(5, 1_000_000_000, 77), (6, 1_033_000_000, None), (9, 1_133_000_000, 300)]
    for frame, (sequence, stamp, original) in zip(frames, stamps, strict=True):
        recorder.write(frame, sequence=sequence, stamp_ns=stamp, original_stamp_ns=original)
    recorder.close()
    recorder.close()
    assert [(r.sequence, r.stamp_ns, r.original_stamp_ns) for r in read_sidecar(
        tmp_path / "run.stamps.csv")] == stamps  # fmt: skip
    shutil.copyfile(conf_path, tmp_path / "run.calib.conf")
    source = open_source(f"video:{out}", clock=ManualClock())
    calibration = ZedFactoryCalibration(conf_path).rectifier(VGA.eye_size).calibration
    assert source.calibration == calibration  # the VGA section, from the frame size
    got = [source.read() for _ in range(4)]
    assert got[3] is None
    read = [f for f in got if f is not None]
    assert [(f.sequence, f.stamp_ns, f.original_stamp_ns) for f in read] == stamps
    source.close()


def test_colour_recording_and_colour_output(
    tmp_path: Path, conf_path: Path, vga_pair: Pair
) -> None:
    video = tmp_path / "colour.avi"
    _write_video(video, _frames(vga_pair, 2), "MJPG", color=True)
    rectifier_for = ZedFactoryCalibration(conf_path).rectifier
    source = VideoFileSource(video, decoder_for(rectifier_for, color=True))
    first = source.read()
    assert first is not None and first.color_left is not None
    assert first.color_left.shape == (376, 672, 3) and first.left.shape == (376, 672)
    # Without a sidecar the container's frame times stamp the frames.
    second = source.read()
    assert second is not None and second.original_stamp_ns is None
    assert second.stamp_ns - first.stamp_ns == pytest.approx(1e9 / 30, abs=2e6)
    source.close()
    assert source.read() is None


def test_recorder_refuses_frames_of_another_size(tmp_path: Path) -> None:
    recorder = Recorder(tmp_path / "x.mkv", (VGA.width, VGA.height), 30)
    with pytest.raises(InputError, match="does not match the recording"):
        recorder.write(np.zeros((720, 2560), np.uint8), sequence=1, stamp_ns=1,
                       original_stamp_ns=None)  # fmt: skip
    recorder.close()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("a,b,c\n", "header must be"),
        ("sequence,stamp_ns,original_stamp_ns\n1,2\n", ":2: expected 3 columns"),
        ("sequence,stamp_ns,original_stamp_ns\n1,x,\n", ":2: stamp_ns: not an integer"),
        ("sequence,stamp_ns,original_stamp_ns\n1,5,\n2,5,\n", ":3: sequence and stamp"),
        # a stray carriage return (csv.Error, found by test_fuzz_recordings) ends the row
        ("sequence,stamp_ns,original_stamp_ns\n1,5\r7,\n", ":2: expected 3 columns, got 2"),
        # a field beyond the csv module's limit
        ("sequence,stamp_ns,original_stamp_ns\n1," + "5" * 200_000, ":2: not CSV: field larger"),
    ],
)
def test_bad_sidecars_name_file_line_and_column(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "run.stamps.csv"
    path.write_text(text)
    with pytest.raises(InputError, match=message):
        read_sidecar(path)


def test_video_without_calibration_is_refused(tmp_path: Path, vga_pair: Pair) -> None:
    video = tmp_path / "bare.mkv"
    _write_video(video, _frames(vga_pair, 1), "FFV1", color=False)
    with pytest.raises(InputError, match="no calibration: pass calib="):
        open_source(f"video:{video}", clock=ManualClock())
    with pytest.raises(InputError, match="unknown parameter"):
        open_source(f"video:{video}?calibration=x", clock=ManualClock())


def test_mjpg_recording_is_readable(tmp_path: Path, conf_path: Path, vga_pair: Pair) -> None:
    out = tmp_path / "lossy.mkv"
    recorder = Recorder(out, (VGA.width, VGA.height), 30, codec="MJPG")
    recorder.write(np.hstack(vga_pair), sequence=1, stamp_ns=5, original_stamp_ns=None)
    recorder.close()
    source = VideoFileSource(out, decoder_for(ZedFactoryCalibration(conf_path).rectifier))
    frame = source.read()
    assert frame is not None and frame.stamp_ns == 5
    expected = ZedFactoryCalibration(conf_path).rectifier(VGA.eye_size).rectify(*vga_pair)[0]
    assert np.mean(np.abs(frame.left.astype(int) - expected)) < 6  # lossy, but the same image
    source.close()
    with pytest.raises(InputError, match="codec must be one of FFV1, MJPG"):
        Recorder(tmp_path / "x.mkv", (VGA.width, VGA.height), 30, codec="H264")


def _damaged_recording(tmp_path: Path, conf_path: Path, how: str, *, sidecar: bool) -> Path:
    """A 20-frame FFV1 recording of noise (so frames are large), truncated at half its bytes or
    with a sixth of its bytes garbled from a third in; the calibration beside it."""
    rng = np.random.default_rng(3)
    out = tmp_path / "run.mkv"
    recorder = Recorder(out, (VGA.width, VGA.height), 30)
    for index in range(20):
        frame = rng.integers(0, 255, (VGA.height, VGA.width), dtype=np.uint8)
        recorder.write(frame, sequence=index, stamp_ns=index + 1, original_stamp_ns=None)
    recorder.close()
    if not sidecar:
        (tmp_path / "run.stamps.csv").unlink()
    data = bytearray(out.read_bytes())
    if how == "truncated":
        del data[len(data) // 2 :]
    else:
        start, length = len(data) // 3, len(data) // 6
        data[start : start + length] = rng.integers(0, 255, length, dtype=np.uint8).tobytes()
    out.write_bytes(bytes(data))
    shutil.copyfile(conf_path, tmp_path / "run.calib.conf")
    return out


def _read_all(spec: str) -> int:
    source = open_source(spec, clock=ManualClock())
    frames = 0
    try:
        while source.read() is not None:
            frames += 1
    finally:
        source.close()
    return frames


@pytest.mark.parametrize("how", ["truncated", "garbled"])
@pytest.mark.parametrize("sidecar", [True, False])
def test_a_video_corrupt_in_the_middle_is_an_error_not_a_short_run(
    tmp_path: Path, conf_path: Path, how: str, sidecar: bool
) -> None:
    video = _damaged_recording(tmp_path, conf_path, how, sidecar=sidecar)
    counted = "stamp lines" if sidecar else "frames in its header"
    with pytest.raises(InputError, match=rf"ends after \d+ of its 20 {counted}: it is truncated"):
        _read_all(f"video:{video}")
    # Cut short on purpose (or by a crash): read as far as it goes when asked to.
    assert 0 < _read_all(f"video:{video}?partial=1") < 20


def test_a_corrupt_video_fails_the_command_with_one_error_line(
    tmp_path: Path, conf_path: Path
) -> None:
    video = _damaged_recording(tmp_path, conf_path, "truncated", sidecar=True)
    command = [sys.executable, "-m", "robotstack", "zed2", "rectify-check", f"video:{video}"]
    command += ["--frames", "100", "--image", str(tmp_path / "check.png")]
    done = subprocess.run(command, capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 2, done.stderr
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith(f"error: {video}: the video ends after "), done.stderr
    assert "Traceback" not in done.stderr


@pytest.mark.parametrize(("width", "fourcc"), [(1343, "MJPG"), (1343, "FFV1"), (1000, "FFV1")])
def test_a_frame_size_no_mode_has_names_the_video_first(
    tmp_path: Path, conf_path: Path, width: int, fourcc: str
) -> None:
    video = tmp_path / ("odd.avi" if fourcc == "MJPG" else "odd.mkv")
    _write_video(video, [np.zeros((VGA.height, width), np.uint8)] * 2, fourcc, color=False)
    with pytest.raises(InputError) as info:
        open_source(f"video:{video}?calib={conf_path}", clock=ManualClock())
    message = str(info.value)
    assert message.startswith(f"{video}: "), message
    # an odd width is not side-by-side; an even one that no mode has is named with the eye size
    assert "is not side-by-side" in message or f"no ZED mode has a {width // 2}x" in message
