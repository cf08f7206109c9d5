"""Real-time scheduling for the driver's and simulator's threads (Linux SCHED_FIFO)."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

from robotstack.errors import ConfigError


def set_fifo_priority(priority: int) -> None:
    """Run the calling thread SCHED_FIFO at ``priority`` (1-99; Linux, root or CAP_SYS_NICE)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError as exc:
        raise ConfigError(
            "SCHED_FIFO needs root or CAP_SYS_NICE", field="realtime_priority"
        ) from exc


@contextlib.contextmanager
def fifo_priority(priority: int | None) -> Iterator[None]:
    """Run the calling thread, and every thread it starts inside, with SCHED_FIFO ``priority``
    (1-99; Linux, needs root or CAP_SYS_NICE); the calling thread gets its own policy back
    afterwards (started threads keep it). ``None`` changes nothing."""
    if priority is None:
        yield
        return
    if not 1 <= priority <= 99:
        raise ConfigError(f"must be in [1, 99], got {priority}", field="realtime_priority")
    policy = os.sched_getscheduler(0)
    param = os.sched_getparam(0)
    set_fifo_priority(priority)
    try:
        yield
    finally:
        os.sched_setscheduler(0, policy, param)
