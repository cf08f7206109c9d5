"""``--record FILE`` under the output rule (robotstack.cli.recording_options.staged_recording):
the file appears only when the run ends, a run that fails before the recorder opened leaves
nothing, one that fails after keeps its partial recording beside the user's file."""

from __future__ import annotations

from contextlib import AbstractContextManager
from pathlib import Path

import click
import pytest

from robotstack.cli.recording_options import StagedRecording, incomplete_path, staged_recording
from robotstack.clock import ManualClock
from robotstack.estimate import PoseEstimate
from robotstack.runtime.records import EstimateRecord

OLD = b"the user's recording\n"
MCAP_MAGIC = b"\x89MCAP0\r\n"


def _stage(record: Path, *, force: bool) -> AbstractContextManager[StagedRecording]:
    return staged_recording(record, foxglove=False, host="127.0.0.1", port=0, force=force)


def test_existing_file_refused_unless_forced(tmp_path: Path) -> None:
    record = tmp_path / "run.mcap"
    record.write_bytes(OLD)
    with pytest.raises(click.BadParameter) as caught, _stage(record, force=False):
        pass
    assert caught.value.param_hint == "--record" and record.read_bytes() == OLD


def test_file_appears_when_the_run_ends(tmp_path: Path) -> None:
    record = tmp_path / "sub" / "run.mcap"
    with _stage(record, force=False) as staged:
        recorder = staged.start(ManualClock(0))
        recorder.record(EstimateRecord(10, PoseEstimate.lost(10, "map1", "map", "no features")))
        assert not record.exists()  # still under its temporary name
    assert record.read_bytes().startswith(MCAP_MAGIC)
    assert [p.name for p in record.parent.iterdir()] == ["run.mcap"]


def test_failed_start_leaves_nothing_and_later_failure_keeps_an_incomplete_file(
    tmp_path: Path,
) -> None:
    record = tmp_path / "run.mcap"
    record.write_bytes(OLD)
    with pytest.raises(RuntimeError), _stage(record, force=True):
        raise RuntimeError("CAN bus down")  # before the recorder opened
    assert [p.name for p in tmp_path.iterdir()] == ["run.mcap"] and record.read_bytes() == OLD

    with pytest.raises(RuntimeError), _stage(record, force=True) as staged:
        lost = PoseEstimate.lost(10, "map1", "map", "no features")
        staged.start(ManualClock(0)).record(EstimateRecord(10, lost))
        raise RuntimeError("crashed mid-run")
    assert record.read_bytes() == OLD
    assert incomplete_path(record).read_bytes().startswith(MCAP_MAGIC)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.incomplete.mcap", "run.mcap"]
