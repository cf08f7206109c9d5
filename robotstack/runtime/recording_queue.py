"""The recording queue: producers hand records over, one drain thread owns the recorder.

The control and camera threads never call the recorder (JPEG encoding, MCAP and WebSocket
writes): each :meth:`RecordingQueue.record` puts one record on a :class:`queue.SimpleQueue`
(its ``put`` never blocks and takes no lock another thread holds while working), and the drain
thread (:meth:`RecordingQueue.start`) hands them to the recorder in the order they were put.
Before :meth:`~RecordingQueue.start` (one thread stepping the loops on a manual clock: tests,
the demo) each record is written at once by its caller. Each channel (the record's kind,
:attr:`~robotstack.runtime.records.EstimateRecord.channel` and the like) has a bound on the
records waiting; a record beyond it is dropped and counted (:meth:`RecordingQueue.drops`), so a
slow or hung recorder costs records, never a control cycle.

Counters are written without locks, each by one thread: the records put and dropped per channel
under the producing thread's id, the records done per channel by the drain thread. A reader sums
them (a figure may be one record behind, never corrupted).
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Mapping

from robotstack.runtime.recorder import Recorder
from robotstack.runtime.records import Record

#: Records that may wait per channel (an image holds its frame: a few; the rest are small).
DEFAULT_CAPACITY = {"image": 4}
DEFAULT_CHANNEL_CAPACITY = 512
#: How long (s) :meth:`RecordingQueue.close` waits for the drain thread to write what is queued.
CLOSE_WAIT_S = 10.0

#: Queued after the last record: close the recorder (then ``None`` ends the drain thread).
_CLOSE = "close"


class RecordingQueue:
    """A :class:`~robotstack.runtime.recorder.Recorder` that queues every record for
    ``recorder``, written by a drain thread of its own (:meth:`start`; until then each record
    is written at once by its caller). ``capacity``: records per channel that may
    be not yet written, the one in the recorder included (default :data:`DEFAULT_CAPACITY`,
    else :data:`DEFAULT_CHANNEL_CAPACITY`)."""

    def __init__(self, recorder: Recorder, *, capacity: Mapping[str, int] | None = None) -> None:
        self.recorder = recorder
        self._capacity = dict(DEFAULT_CAPACITY if capacity is None else capacity)
        self._queue: queue.SimpleQueue[Record | str | None] = queue.SimpleQueue()
        self._put: dict[tuple[str, int], int] = {}  # (channel, producer thread id) -> records
        self._dropped: dict[tuple[str, int], int] = {}
        self._done: dict[str, int] = {}  # drain thread only
        self._thread: threading.Thread | None = None
        self._closed = False
        self.error: str | None = None  # the recorder's first failure (it is kept being called)
        self.failures = 0
        self.hung = False  # close() gave up waiting for the drain thread

    # -- producers (any thread; never block) -------------------------------------------------

    def record(self, record: Record) -> None:
        """Queue ``record`` (its kind's :attr:`channel` bounds it); never blocks."""
        channel = record.channel
        if self._thread is None and not self._closed:
            self._write(channel, record)
            return
        key = (channel, threading.get_ident())
        if self._closed or self._waiting(channel) >= self._capacity.get(
            channel, DEFAULT_CHANNEL_CAPACITY
        ):
            self._dropped[key] = self._dropped.get(key, 0) + 1
            return
        self._put[key] = self._put.get(key, 0) + 1
        self._queue.put(record)

    def _waiting(self, channel: str) -> int:
        put = sum(n for (ch, _), n in list(self._put.items()) if ch == channel)
        return put - self._done.get(channel, 0)

    # -- figures -------------------------------------------------------------------------------

    def drops(self) -> dict[str, int]:
        """Records dropped so far, per channel (only channels with drops)."""
        out: dict[str, int] = {}
        for (channel, _), n in list(self._dropped.items()):
            out[channel] = out.get(channel, 0) + n
        return out

    def written(self) -> dict[str, int]:
        """Records handed to the recorder so far, per channel."""
        return dict(self._done)

    # -- the drain thread ----------------------------------------------------------------------

    def start(self) -> None:
        """Start the drain thread (once)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._main, name="recording", daemon=True)
            self._thread.start()

    def _main(self) -> None:
        while (item := self._queue.get()) is not None:
            if isinstance(item, str):
                self._write("close", None)
            else:
                self._write(item.channel, item)

    def _write(self, channel: str, record: Record | None) -> None:
        """Hand ``record`` to the recorder (``None``: close it)."""
        try:
            if record is None:
                self.recorder.close()
            else:
                self.recorder.record(record)
        except Exception as exc:  # a failing recorder costs records, never the run
            self.failures += 1
            if self.error is None:
                self.error = f"recorder failed on {channel}: {type(exc).__name__}: {exc}"
        self._done[channel] = self._done.get(channel, 0) + 1

    def close(self) -> None:
        """Refuse new records, write what is queued and close the recorder (in the drain thread
        when it runs, waiting up to :data:`CLOSE_WAIT_S`; :attr:`hung` when it did not finish in
        time: a hung recorder is left to its daemon thread)."""
        if self._closed:
            return
        self._closed = True
        if self._thread is None:
            self._write("close", None)
            return
        self._queue.put(_CLOSE)
        self._queue.put(None)
        self._thread.join(CLOSE_WAIT_S)
        self.hung = self._thread.is_alive()
        if self.hung and self.error is None:
            self.error = f"recorder still busy {CLOSE_WAIT_S:g} s after close: records lost"
