"""The recording queue: a producer never waits for the recorder, records beyond the bound are
dropped and counted per channel, the drain thread writes in order and closes the recorder, and the
runtime's control step completes while the recorder is blocked (the raw CAN frames of its driver
included)."""

from __future__ import annotations

import threading
import time
from pathlib import Path

from navigation_scripted import build, load, run

from robotstack.clock import ManualClock
from robotstack.runtime.recorder import NullRecorder
from robotstack.runtime.recording_queue import RecordingQueue
from robotstack.runtime.records import CommandRecord, DiagnosticRecord, ImageRecord, Record


class BlockedRecorder(NullRecorder):
    """Every call waits until ``go`` is set (a recorder hung on its disk or network); calls are
    kept in order with the thread that made them."""

    def __init__(self) -> None:
        self.go = threading.Event()
        self.entered = threading.Event()
        self.calls: list[tuple[str, object]] = []
        self.threads: set[int] = set()
        self.closed = False

    def _call(self, name: str, value: object) -> None:
        self.entered.set()
        self.go.wait(10.0)
        self.calls.append((name, value))
        self.threads.add(threading.get_ident())

    def record(self, record: Record) -> None:
        self._call(record.channel, record.log_ns)

    def close(self) -> None:
        self.closed = True


def test_a_producer_never_waits_for_a_blocked_recorder() -> None:
    recorder = BlockedRecorder()
    recording = RecordingQueue(recorder, capacity={"diagnostic": 10})
    recording.start()
    try:
        recording.record(DiagnosticRecord(0, "first", False))
        assert recorder.entered.wait(5.0)  # the drain thread is now stuck in the recorder
        started = time.perf_counter()
        for i in range(1, 1001):
            recording.record(DiagnosticRecord(i, "more", False))
        elapsed = time.perf_counter() - started
        assert elapsed < 0.5, elapsed  # 1000 records in well under the recorder's 10 s wait
        # 10 are not written yet (the one in the recorder among them), the rest were dropped
        # and counted on their channel
        assert recording.drops() == {"diagnostic": 1001 - 10}
    finally:
        recorder.go.set()
        recording.close()
    assert not recording.hung
    assert [value for _, value in recorder.calls] == list(range(10))  # in order
    assert recorder.threads != {threading.get_ident()} and recorder.closed


def test_channels_have_their_own_bounds() -> None:
    recorder = BlockedRecorder()
    recording = RecordingQueue(recorder, capacity={"image": 1, "command": 100})
    recording.start()
    try:
        recording.record(CommandRecord(0, (0.0, 0.0), (0.0, 0.0)))
        assert recorder.entered.wait(5.0)
        frame = object()
        for _ in range(5):
            recording.record(ImageRecord(0, frame))  # type: ignore[arg-type]
        for i in range(1, 6):
            recording.record(CommandRecord(i, (0.0, 0.0), (0.0, 0.0)))
        assert recording.drops() == {"image": 4}  # commands kept despite the full image channel
    finally:
        recorder.go.set()
        recording.close()
    assert [name for name, _ in recorder.calls].count("command") == 6


def test_before_start_records_are_written_by_the_caller() -> None:
    recorder = BlockedRecorder()
    recorder.go.set()
    recording = RecordingQueue(recorder)
    recording.record(DiagnosticRecord(7, "now", False))
    assert recorder.calls == [("diagnostic", 7)] and recorder.threads == {threading.get_ident()}
    recording.close()
    assert recorder.closed


def test_a_failing_recorder_costs_records_not_the_run() -> None:
    class Broken(NullRecorder):
        def record(self, record: Record) -> None:
            raise OSError("disk full")

    recording = RecordingQueue(Broken())
    recording.start()
    recording.record(DiagnosticRecord(0, "a", False))
    recording.record(DiagnosticRecord(1, "b", False))
    recording.close()
    assert recording.failures == 2
    assert recording.error == "recorder failed on diagnostic: OSError: disk full"


def test_the_control_step_completes_while_the_recorder_is_blocked(tmp_path: Path) -> None:
    clock = ManualClock(1_000_000_000)
    recorder = BlockedRecorder()
    runtime, _ = build(load(tmp_path), clock, recorder=recorder)
    assert runtime.recording is not None
    runtime.recording.start()  # as runtime.start() does: the drain thread owns the recorder
    try:
        run(runtime, clock, 2)  # the first records reach the recorder, which blocks
        assert recorder.entered.wait(5.0)
        started = time.perf_counter()
        commands = run(runtime, clock, 600)  # CAN frames, commands, images, selection records
        elapsed = time.perf_counter() - started
        assert commands[-1].state.value == "following", commands[-1].reason
        assert elapsed < 8.0  # less than one record's wait in the blocked recorder (10 s)
        drops = runtime.recording.drops()
        assert drops.get("can_frame", 0) > 0 and drops.get("command", 0) > 0
        assert runtime.status().recording_dropped == sum(drops.values())
        assert runtime.summary().recording_drops == drops
    finally:
        recorder.go.set()
        runtime.close()
