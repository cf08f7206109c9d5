"""The demo end to end: maps 1-4 (built or cached), then one closed-loop drive per condition,
in parallel worker processes (multiprocessing ``spawn``; tasks and results are plain data), with
rich progress bars, then report.json, the Table II print and the figures.

Output folder layout (docs/demo.md): ``report.json``, ``demo.log``, and per condition
``cond<c>/`` with ``trace.csv``, ``run.log``, ``fig4.png``, ``fig5.png`` and TUM files
``ground_truth.tum``, ``selected.tum``, ``odometry.tum``, ``map<m>.tum``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import multiprocessing
import os
import queue
from collections.abc import Callable, Mapping, Sequence
from multiprocessing.pool import AsyncResult
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from robotstack.clock import MonotonicClock
from robotstack.localizers.visual.mapfile import load_map
from robotstack.outputs import atomic_output, check_outputs
from robotstack.runtime.blas import single_threaded_blas
from robotstack.runtime.demo.maps import align_maps, build_or_load
from robotstack.runtime.demo.plots import write_fig4, write_fig5
from robotstack.runtime.demo.report import (
    SCHEMA,
    condition_summary,
    goals,
    print_table_ii,
    write_condition_files,
    write_report,
)
from robotstack.runtime.demo.session import run_condition
from robotstack.runtime.demo.settings import DemoSettings

#: This process's sink of progress messages (task key, done, total): the queue to the main
#: process in a worker, a direct updater in the main process, or None.
_SINK: dict[str, Any] = {"queue": None}


def _init_worker(progress_queue: Any) -> None:
    single_threaded_blas()
    _SINK["queue"] = progress_queue


def _report(key: str) -> Callable[[int, int], None]:
    def send(done: int, total: int) -> None:
        sink = _SINK["queue"]
        if sink is not None:
            sink.put((key, done, total))

    return send


def map_task(settings: DemoSettings, condition_id: int, cache_dir: str) -> dict[str, Any]:
    """Worker: build or load the map of one condition; plain data back."""
    clock = MonotonicClock()
    start = clock.now_ns()
    path, built = build_or_load(
        settings, condition_id, Path(cache_dir), progress=_report(f"map{condition_id}")
    )
    return {
        "condition": condition_id,
        "path": str(path),
        "built": built,
        "wall_s": (clock.now_ns() - start) / 1e9,
    }


def drive_task(
    settings: DemoSettings,
    condition_id: int,
    map_paths: dict[str, str],
    out_dir: str,
    record: str | None,
    *,
    realtime: bool = False,
    realtime_priority: int | None = None,
    force: bool = False,
) -> dict[str, Any]:
    """Worker: drive one condition (``realtime``: through the runtime's threads, SCHED_FIFO
    ``realtime_priority`` when given), write its files and figures; its report entry back.
    The recording follows the output rule (:func:`robotstack.outputs.atomic_output`): written
    under a temporary name and renamed onto ``record`` only when the drive ran to its end, so
    a drive that fails leaves the file that was there (an existing one only with ``force``)."""
    clock = MonotonicClock()
    start = clock.now_ns()
    staging = (
        atomic_output(Path(record), force=force, create_parents=True)
        if record
        else contextlib.nullcontext(None)
    )
    with staging as record_path:
        result = run_condition(
            settings,
            condition_id,
            {name: Path(p) for name, p in map_paths.items()},
            reference_map=next(iter(map_paths)),
            record_path=record_path,
            progress=_report(f"run{condition_id}"),
            realtime=realtime,
            realtime_priority=realtime_priority,
        )
    folder = Path(out_dir) / f"cond{condition_id}"
    errors = write_condition_files(result, folder)
    write_fig4(folder / "fig4.png", result, errors)
    write_fig5(folder / "fig5.png", result)
    summary = condition_summary(result)
    summary["wall_s"] = (clock.now_ns() - start) / 1e9
    summary["files"] = sorted(p.name for p in folder.iterdir())
    if record:
        summary["recording"] = record
    return summary


def record_paths(record: Path | None, driven: Sequence[int]) -> dict[int, Path]:
    """The MCAP file of each driven condition (none without ``record``): ``record`` itself for
    a single condition, else ``<stem>-cond<c><suffix>`` beside it."""
    if record is None:
        return {}
    if len(driven) == 1:
        return {driven[0]: record}
    suffix = record.suffix or ".mcap"
    return {c: record.with_name(f"{record.stem}-cond{c}{suffix}") for c in driven}


def run_demo(
    settings: DemoSettings,
    *,
    out_dir: Path,
    cache_dir: Path,
    workers: int = 2,
    record: Path | None = None,
    console: Console | None = None,
    realtime: bool = False,
    realtime_priority: int | None = None,
    force: bool = False,
) -> dict[str, Any]:
    """Run the whole demo (see the module docstring); returns the report written.
    ``realtime``: each drive runs through the runtime's threads on the real clock, one after
    the other in this process (its localization worker is a child process, and a real-time
    drive needs the machine to itself). The recordings (:func:`record_paths`) are checked
    before anything runs and refused when they exist unless ``force``."""
    recordings = record_paths(record, settings.driven)
    check_outputs(list(recordings.values()), force=force, create_parents=True)
    console = console or Console()
    clock = MonotonicClock()
    start = clock.now_ns()
    out_dir.mkdir(parents=True, exist_ok=True)
    log: list[str] = []
    conditions = settings.conditions
    with _Executor(workers) as executor, _progress(console) as progress:
        bars = {f"map{c}": progress.add_task(f"map {c} (cond {c})", total=None) for c in conditions}
        bars.update(
            {f"run{c}": progress.add_task(f"drive cond {c}", total=None) for c in settings.driven}
        )
        maps_start = clock.now_ns()
        map_results = executor.run(
            [(map_task, (settings, c, str(cache_dir))) for c in conditions], progress, bars
        )
        maps_s = (clock.now_ns() - maps_start) / 1e9
        built = {f"map{r['condition']}": Path(r["path"]) for r in map_results}
        for r in map_results:
            verb = "built" if r["built"] else "reused"
            log.append(f"map{r['condition']}: {verb} {r['path']} in {r['wall_s']:.1f} s")
        align_start = clock.now_ns()
        aligned = align_maps(settings, built, cache_dir)
        align_s = (clock.now_ns() - align_start) / 1e9
        map_paths = {name: str(path) for name, (path, _) in aligned.items()}
        runs_start = clock.now_ns()
        drives = _Executor(1) if realtime else executor
        summaries = drives.run(
            [
                (
                    functools.partial(
                        drive_task,
                        realtime=realtime,
                        realtime_priority=realtime_priority,
                        force=force,
                    ),
                    (
                        settings,
                        c,
                        map_paths,
                        str(out_dir),
                        str(recordings[c]) if c in recordings else None,
                    ),
                )
                for c in settings.driven
            ],
            progress,
            bars,
        )
        runs_s = (clock.now_ns() - runs_start) / 1e9
    report: dict[str, Any] = {
        "schema": SCHEMA,
        "mode": "realtime" if realtime else "stepped",
        "realtime_priority": realtime_priority,
        "settings": dataclasses.asdict(settings),
        "maps": {
            name: {
                "path": map_paths[name],
                "builder": settings.mapper,
                "built": r["built"],
                "wall_s": r["wall_s"],
                **_map_figures(Path(map_paths[name])),
                **aligned[name][1],
            }
            for name, r in zip(map_paths, map_results, strict=True)
        },
        "conditions": {str(s["condition"]): s for s in summaries},
        "timing": {
            "maps_s": maps_s,
            "align_s": align_s,
            "drives_s": runs_s,
            "total_s": (clock.now_ns() - start) / 1e9,
            "workers": workers,
            "cpu_count": os.cpu_count(),
        },
    }
    report["goals"] = goals(report)
    for s in summaries:
        log.append(f"cond{s['condition']}: {s['end_reason']} ({s['wall_s']:.1f} s wall)")
    (out_dir / "demo.log").write_text("\n".join(log) + "\n", encoding="utf-8")
    write_report(out_dir / "report.json", report)
    print_table_ii(console, report)
    return report


def _map_figures(path: Path) -> dict[str, Any]:
    visual_map = load_map(path)
    return {"keyframes": visual_map.n_keyframes, "points": visual_map.n_points}


def _progress(console: Console) -> Progress:
    return Progress(
        TextColumn("{task.description:<18}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
        transient=False,
    )


class _DirectProgress:
    """Queue-like sink that updates the bars at once (tasks run in this process)."""

    def __init__(self, progress: Progress, bars: Mapping[str, Any]) -> None:
        self._progress = progress
        self._bars = bars

    def put(self, item: tuple[str, int, int]) -> None:
        key, done, total = item
        if key in self._bars:
            self._progress.update(self._bars[key], completed=done, total=total)


Task = tuple[Callable[..., dict[str, Any]], tuple[Any, ...]]


class _Executor:
    """Runs tasks in ``workers`` spawned processes (or in this process for ``workers == 1``)
    and forwards their progress messages to the rich bars."""

    def __init__(self, workers: int) -> None:
        self.workers = max(1, workers)
        self._pool: Any = None
        self._queue: Any = None

    def __enter__(self) -> _Executor:
        if self.workers > 1:
            context = multiprocessing.get_context("spawn")
            self._queue = context.Queue()
            self._pool = context.Pool(
                self.workers, initializer=_init_worker, initargs=(self._queue,)
            )
        return self

    def __exit__(self, *exc: object) -> None:
        if self._pool is not None:
            self._pool.terminate() if exc[0] is not None else self._pool.close()
            self._pool.join()

    def run(self, tasks: list[Task], progress: Progress, bars: Mapping[str, Any]) -> list[Any]:
        """Run ``tasks`` (function, args); results in task order."""
        if self._pool is None:
            _init_worker(_DirectProgress(progress, bars))
            try:
                return [function(*args) for function, args in tasks]
            finally:
                _init_worker(None)
        pending: list[AsyncResult[dict[str, Any]]] = [
            self._pool.apply_async(function, args) for function, args in tasks
        ]
        while not all(p.ready() for p in pending):
            self._drain(self._queue, progress, bars, wait_s=0.2)
        self._drain(self._queue, progress, bars)
        return [p.get() for p in pending]

    @staticmethod
    def _drain(
        source: Any, progress: Progress, bars: Mapping[str, Any], wait_s: float = 0.0
    ) -> None:
        block = wait_s > 0
        while True:
            try:
                key, done, total = source.get(timeout=wait_s) if block else source.get_nowait()
            except queue.Empty:
                return
            block = False
            if key in bars:
                progress.update(bars[key], completed=done, total=total)
