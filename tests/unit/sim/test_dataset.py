"""Recordings: ``robotstack sim record`` writes a dataset, ``dataset:DIR`` replays it."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from robotstack.cli.sim import sim
from robotstack.clock import ManualClock
from robotstack.drivers.joyunit import load_profile
from robotstack.drivers.joyunit.logs import odometry_from_log
from robotstack.errors import InputError
from robotstack.runtime.sim_record import RecordSettings, record
from robotstack.sim.camera import camera_mount
from robotstack.sim.dataset import Dataset, DatasetSource, DatasetWriter
from robotstack.sim.renderer import StereoRenderer
from robotstack.sim.world import load_world
from robotstack.sources import open_source

FRAMES = 6


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("rec") / "night"
    settings = RecordSettings(condition="4", route="quick", fps=4.0, max_frames=FRAMES, seed=9)
    summary = record(out, settings)
    assert summary.frames == FRAMES
    assert summary.can_frames > 100
    return out


def test_recording_holds_frames_truth_odometry_can_and_metadata(recording: Path) -> None:
    dataset = Dataset(recording)
    meta = dataset.metadata
    assert meta["world"] == "office"
    assert meta["condition"] == {
        "id": 4,
        "name": "night-closed",
        "time_of_day": "night",
        "blinds": "closed",
    }
    assert meta["route"]["name"] == "quick"
    assert meta["seed"] == 9
    assert dataset.calibration.width == 672
    np.testing.assert_allclose(dataset.T_base_cam, camera_mount())
    assert len(dataset.frames) == FRAMES
    stamps = [row.stamp_ns for row in dataset.frames]
    assert stamps == [k * 250_000_000 for k in range(FRAMES)]
    truth = dataset.ground_truth()
    assert list(truth.stamps_ns) == stamps
    odometry = dataset.odometry()
    assert odometry.stamps_ns[-1] >= stamps[-1] - 20_000_000
    # The chair moved forward along the quick route's first leg.
    poses = truth.poses2d()
    assert poses[-1].x > poses[0].x + 0.2
    assert abs(poses[-1].y - 2.5) < 0.05


def test_frames_are_the_views_at_the_ground_truth_poses(recording: Path) -> None:
    dataset = Dataset(recording)
    world = load_world("office")
    renderer = StereoRenderer(world, seed=9)
    condition = world.condition(4)
    for index, pose in enumerate(dataset.ground_truth().poses2d()):
        stored = dataset.load_frame(index)
        fresh = renderer.render(pose, condition, sequence=stored.sequence)
        assert np.abs(stored.left.astype(int) - fresh.left).mean() < 0.5
        assert np.abs(stored.right.astype(int) - fresh.right).mean() < 0.5


def test_can_log_replays_to_the_recorded_odometry(recording: Path) -> None:
    dataset = Dataset(recording)
    replayed, stats = odometry_from_log(dataset.file("can_log"), load_profile("joyunit-x"))
    recorded = dataset.odometry()
    np.testing.assert_array_equal(replayed.stamps_ns, recorded.stamps_ns)
    np.testing.assert_allclose(replayed.rows, recorded.rows, atol=1e-6)
    assert stats.used == len(recorded)


def test_dataset_source_replays_the_frames(recording: Path) -> None:
    clock = ManualClock(7)
    source = open_source(f"dataset:{recording}?step=2", clock=clock)
    assert isinstance(source, DatasetSource)
    frames = []
    while (frame := source.read()) is not None:
        frames.append(frame)
    assert [f.sequence for f in frames] == [0, 2, 4]
    assert [f.stamp_ns for f in frames] == [0, 500_000_000, 1_000_000_000]
    first = cv2.imread(str(recording / "left" / "000000.png"), cv2.IMREAD_GRAYSCALE)
    np.testing.assert_array_equal(frames[0].left, first)
    live = open_source(f"dataset:{recording}?stamps=clock&limit=2", clock=clock)
    one, two = live.read(), live.read()
    assert one is not None and two is not None and live.read() is None
    assert (one.stamp_ns, two.stamp_ns) == (7, 8)  # clock stamps, strictly increasing
    assert (one.original_stamp_ns, two.original_stamp_ns) == (0, 250_000_000)


def _copy(recording: Path, tmp_path: Path) -> Path:
    target = tmp_path / "copy"
    shutil.copytree(recording, target)
    return target


def test_broken_datasets_are_reported_with_file_and_field(recording: Path, tmp_path: Path) -> None:
    with pytest.raises(InputError, match="not a dataset folder"):
        Dataset(tmp_path)
    broken = _copy(recording, tmp_path)
    meta = json.loads((broken / "metadata.json").read_text())
    meta["version"] = 99
    (broken / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(InputError, match="version"):
        Dataset(broken)
    meta["version"] = 1
    meta["calibration"]["fx"] = "wide"
    (broken / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(InputError, match=r"calibration\.fx"):
        Dataset(broken)
    meta["calibration"]["fx"] = 350.0
    meta["files"]["groundtruth"] = "../../etc/passwd"
    (broken / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(InputError, match="leaves the dataset folder"):
        Dataset(broken).ground_truth()
    meta["files"]["groundtruth"] = "groundtruth.tum"
    (broken / "metadata.json").write_text(json.dumps(meta))
    lines = (broken / "frames.csv").read_text().splitlines()
    (broken / "frames.csv").write_text("\n".join([*lines[:3], "3,x,left/a.png"]) + "\n")
    with pytest.raises(InputError, match=r"frames.csv:4"):
        Dataset(broken)
    (broken / "frames.csv").write_text("\n".join(lines) + "\n")
    cv2.imwrite(str(broken / "left" / "000001.png"), np.zeros((10, 10), np.uint8))
    with pytest.raises(InputError, match=r"000001\.png"):
        Dataset(broken).load_frame(1)


def test_writer_refuses_to_overwrite_a_dataset(recording: Path) -> None:
    with pytest.raises(InputError, match="already exists"):
        DatasetWriter(recording, calibration=Dataset(recording).calibration)


def test_sim_record_command(tmp_path: Path) -> None:
    out = tmp_path / "cli"
    result = CliRunner().invoke(
        sim,
        [
            "record",
            "--condition",
            "2",
            "--route",
            "quick",
            "--fps",
            "2",
            "--max-frames",
            "2",
            "--ideal-drive",
            str(out),
        ],
    )
    assert result.exit_code == 0, result.output
    assert "2 frames" in result.output
    assert Dataset(out).metadata["drive_noise"] == "none"
    preview = tmp_path / "preview.png"
    result = CliRunner().invoke(sim, ["render", "--at", "30", "--all-conditions", str(preview)])
    assert result.exit_code == 0, result.output
    image = cv2.imread(str(preview), cv2.IMREAD_GRAYSCALE)
    assert image.shape == (4 * 376, 2 * 672)


def test_a_recording_is_reproducible_for_a_seed(recording: Path, tmp_path: Path) -> None:
    again = tmp_path / "again"
    record(again, RecordSettings(condition="4", route="quick", fps=4.0, max_frames=FRAMES, seed=9))
    names = sorted(p.relative_to(recording) for p in recording.rglob("*") if p.is_file())
    assert names == sorted(p.relative_to(again) for p in again.rglob("*") if p.is_file())
    for name in names:
        assert (recording / name).read_bytes() == (again / name).read_bytes(), name


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        ('"width": 1e400', r"calibration\.width: must be an integer, got inf"),
        ('"width": NaN', r"calibration\.width: must be an integer, got nan"),
        ('"width": 63.5', r"calibration\.width: must be an integer, got 63\.5"),
    ],
)
def test_an_image_size_that_is_not_an_integer_is_named(
    recording: Path, tmp_path: Path, edit: str, message: str
) -> None:
    """int() of a JSON inf or NaN raised OverflowError/ValueError; 63.5 was cut to 63."""
    broken = _copy(recording, tmp_path)
    text = (broken / "metadata.json").read_text()
    width = json.loads(text)["calibration"]["width"]
    (broken / "metadata.json").write_text(text.replace(f'"width": {width}', edit, 1))
    with pytest.raises(InputError, match=message):
        Dataset(broken)


def test_a_frame_list_the_csv_module_rejects_is_named(recording: Path, tmp_path: Path) -> None:
    """A field beyond the csv module's limit raised csv.Error (a stray carriage return did too
    before the file was read with newline="": found by test_fuzz_recordings)."""
    broken = _copy(recording, tmp_path)
    lines = (broken / "frames.csv").read_text().splitlines()
    lines[2] += "x" * 200_000
    (broken / "frames.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=r"frames\.csv:3: not CSV: field larger"):
        Dataset(broken)


@pytest.mark.parametrize("name", ["metadata.json", "frames.csv"])
def test_a_dataset_file_that_is_not_utf8_is_named(
    recording: Path, tmp_path: Path, name: str
) -> None:
    """Reading raised UnicodeDecodeError (metadata.json at read, frames.csv mid-row)."""
    broken = _copy(recording, tmp_path)
    (broken / name).write_bytes((broken / name).read_bytes() + b"\xff\xfe")
    with pytest.raises(InputError, match=rf"{name}: not UTF-8 text"):
        Dataset(broken)
