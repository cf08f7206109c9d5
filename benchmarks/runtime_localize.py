"""The navigation runtime's own localization path at the chair's camera mode: HD720 at 15 Hz,
four maps, two of them lost and relocalizing.

Run: ``.venv/bin/python benchmarks/runtime_localize.py [--seconds 20] [--fps 15]
[--mode hd720|vga] [--maps 4] [--modes process,thread] [--fifo 10] [--json out.json]``.

The whole runtime runs as ``robotstack navigate`` runs it (control thread at 50 Hz, camera
thread, the localization worker processes or the camera thread, selector step, Joy Unit
simulator peer on a virtual bus, wheel odometry, follower, smoother, supervisor), on a real
monotonic clock; the robot file and the control-step timing are :mod:`runtime_jitter`'s. The
camera is :class:`PacedCamera`: the 51 KITTI frames of ``../shared/data/kitti-stereo-seq2``
resized to the mode (HD720 1280x720, VGA 672x376; intrinsics scaled alike, as
:mod:`visual_localize` does), replayed round and round at ``--fps``, each stamped at its
exposure time; a frame not read before the next one is exposed is dropped, as the camera's
one-frame buffer drops it. Maps (built at the mode, cached under ``--cache``): ``map1`` from
the even frames and ``map2`` from the odd ones at their ground-truth poses (they track),
``map3`` and ``map4`` from the same frames mirrored left-right at the same poses: the camera
never sees that place, so these two are lost for the whole run and relocalize under their
interval and the worker's per-frame budget. ``--maps N`` runs map1..mapN. The front end has
:data:`N_FEATURES` features per frame (``configs/wheelchair.toml``'s 1500 at HD720).

Figures per mode: frames exposed, read, localized (selector step handed to the control loop),
dropped (exposed but never localized), OK per map; wall Hz (localized / s); CPU ms per frame of
each stage (the front end's calling thread and each map, the image transfer into shared memory,
the selector step), of each worker process and of this process; relocalization tries granted /
deferred, frames a lost map skipped (a newer one waiting); latency from frame stamp to the
selector step handed over, p50/p99/max, and its parts: stamp to submitted to the worker, submitted
to estimates collected; the not-OK reasons per map; the control
loop's command lateness (end of the step, CAN frame sent, minus its deadline) p50/p99/max. The
machine may be shared: the CPU figures hold however loaded it is, wall Hz and latencies only on
an idle machine.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping
from pathlib import Path

import cv2
import numpy as np
from runtime_jitter import KITTI_DIR, MOUNT, time_control_step
from runtime_jitter import write_config as write_robot_file
from visual_localize import MODES, resized_frames

from robotstack.clock import NS_PER_S, Clock, MonotonicClock
from robotstack.datasets.kitti import read_kitti_ground_truth
from robotstack.estimate import PoseEstimate
from robotstack.evaluation import to_matrices
from robotstack.localizers.visual.frontend import FrontEnd, FrontEndConfig
from robotstack.localizers.visual.mapfile import save_map
from robotstack.localizers.visual.posed_map import map_from_posed_frames
from robotstack.runtime.assembly import build_runtime
from robotstack.runtime.navigator import LocalizationStep
from robotstack.runtime.robot_config import load_robot_config
from robotstack.runtime.run_status import percentiles_ms
from robotstack.runtime.worker import ProcessLocalizer
from robotstack.stereo import StereoCalibration, StereoFrame

#: The maps: (first frame, step, mirrored).
MAPS = {"map1": (0, 2, False), "map2": (1, 2, False), "map3": (0, 2, True), "map4": (1, 2, True)}
#: ORB features per frame by mode (HD720: as configs/wheelchair.toml sets it; VGA: as
#: visual_localize.py runs it).
N_FEATURES = {"hd720": 1500, "vga": 1000}


def mirrored(frame: StereoFrame) -> StereoFrame:
    """The frame flipped left-right (a place the camera never sees; same calibration)."""
    return StereoFrame(
        frame.stamp_ns,
        np.ascontiguousarray(frame.left[:, ::-1]),
        np.ascontiguousarray(frame.right[:, ::-1]),
        frame.calibration,
        frame.sequence,
    )


def build_maps(frames: list[StereoFrame], cache: Path, n_features: int) -> None:
    """The four maps of :data:`MAPS` at the frames' resolution, at the ground-truth poses."""
    if all((cache / f"{name}.map").is_file() for name in MAPS):
        return
    cache.mkdir(parents=True, exist_ok=True)
    front_end = FrontEnd(FrontEndConfig(n_features=n_features))
    gt = read_kitti_ground_truth(KITTI_DIR)
    assert gt is not None
    T_world_cam = to_matrices(gt)
    T_map_cam = MOUNT @ np.linalg.inv(T_world_cam[0]) @ T_world_cam
    for name, (start, step, flip) in MAPS.items():
        chosen = frames[start::step]
        features = [front_end.extract(mirrored(f) if flip else f) for f in chosen]
        visual_map = map_from_posed_frames(
            features, list(T_map_cam[start::step]), T_base_cam=MOUNT, condition=name
        )
        save_map(visual_map, cache / f"{name}.map")


class PacedCamera:
    """``frames`` round and round as a camera exposing one every ``1/fps`` s from the first
    read: :meth:`read` returns the newest exposed frame not read yet (waiting for the next
    exposure when it was read), stamped at its exposure; the frames exposed in between were
    dropped (:attr:`dropped`)."""

    def __init__(self, frames: list[StereoFrame], clock: Clock, fps: float) -> None:
        self._frames = frames
        self._clock = clock
        self._period_ns = round(NS_PER_S / fps)
        self._start_ns: int | None = None
        self._last = -1
        self._closed = threading.Event()
        self.calibration: StereoCalibration = frames[0].calibration
        self.read_count = 0
        self.dropped = 0

    def exposed(self, now_ns: int) -> int:
        """Frames exposed up to ``now_ns``."""
        if self._start_ns is None:
            return 0
        return (now_ns - self._start_ns) // self._period_ns + 1

    def read(self) -> StereoFrame | None:
        now = self._clock.now_ns()
        if self._start_ns is None:
            self._start_ns = now
        index = self.exposed(now) - 1
        if index <= self._last:
            index = self._last + 1
            wait_ns = self._start_ns + index * self._period_ns - now
            if self._closed.wait(max(0, wait_ns) / NS_PER_S):
                return None
        if self._closed.is_set():
            return None
        self.dropped += index - self._last - 1
        self._last = index
        self.read_count += 1
        frame = self._frames[index % len(self._frames)]
        stamp_ns = self._start_ns + index * self._period_ns
        return StereoFrame(
            stamp_ns, frame.left, frame.right, frame.calibration, index, frame.stamp_ns
        )

    def close(self) -> None:
        self._closed.set()


def count_selector(
    runtime_select: Callable[[int, Mapping[str, PoseEstimate]], LocalizationStep],
) -> tuple[
    Callable[[int, Mapping[str, PoseEstimate]], LocalizationStep],
    dict[str, int],
    list[int],
    Counter[tuple[str, str]],
]:
    """Wrap the selector step: OK estimates per map, the step's CPU time (ns) per frame, and the
    reasons of the estimates that were not OK (map, reason with its numbers as ``N``)."""
    ok: dict[str, int] = {}
    cpu: list[int] = []
    reasons: Counter[tuple[str, str]] = Counter()

    def select(stamp_ns: int, estimates: Mapping[str, PoseEstimate]) -> LocalizationStep:
        for name, estimate in estimates.items():
            ok[name] = ok.get(name, 0) + int(estimate.ok)
            if not estimate.ok:
                reasons[name, re.sub(r"\d+(\.\d+)?", "N", estimate.error or "")] += 1
        start = time.thread_time_ns()
        step = runtime_select(stamp_ns, estimates)
        cpu.append(time.thread_time_ns() - start)
        return step

    return select, ok, cpu, reasons


class LatencyParts:
    """Wraps a worker's ``submit`` and ``collect`` to time each frame's way (ns, ``clock``):
    frame stamp to submitting (the camera's wait for a free slot and the read), submitting to
    estimates collected (front end, maps and the waits for a core or for the other frame)."""

    def __init__(self, worker: ProcessLocalizer, clock: Clock) -> None:
        self._clock = clock
        self._submit, self._collect = worker.submit, worker.collect
        self._submitted: dict[int, int] = {}
        self.to_submit_ns: list[int] = []
        self.to_collect_ns: list[int] = []
        worker.submit = self.submit  # type: ignore[method-assign]
        worker.collect = self.collect  # type: ignore[method-assign]

    def submit(self, stamp_ns: int, frame: StereoFrame) -> None:
        now = self._clock.now_ns()  # before the send: the collector may not pop it earlier
        self._submitted[stamp_ns] = now
        self.to_submit_ns.append(now - stamp_ns)
        self._submit(stamp_ns, frame)

    def collect(self) -> tuple[int, dict[str, PoseEstimate]]:
        stamp_ns, estimates = self._collect()
        self.to_collect_ns.append(self._clock.now_ns() - self._submitted.pop(stamp_ns))
        return stamp_ns, estimates


def process_cpu_s(pid: int) -> float:
    """User + system CPU time (s) of process ``pid`` so far (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class Sampler:
    """Samples, at each status callback of the run, the frames localized, the clock and the CPU
    time of this process and of the worker processes (``pids``: name → pid): the figures come
    from the second and the last sample, so neither the maps' loading nor the shutdown is in
    them."""

    def __init__(self, clock: Clock, frames: Callable[[], int], pids: dict[str, int]) -> None:
        self._clock = clock
        self._frames = frames
        self._pids = pids
        self.samples: list[tuple[int, int, dict[str, float]]] = []

    def __call__(self, _status: object) -> None:
        cpu = {name: process_cpu_s(pid) for name, pid in self._pids.items()}
        cpu["navigation process"] = time.process_time()
        self.samples.append((self._clock.now_ns(), self._frames(), cpu))

    def rates(self) -> tuple[float, dict[str, float], int]:
        """Frames/s, CPU ms per frame of each process, frames counted."""
        (t0, f0, c0), (t1, f1, c1) = self.samples[1], self.samples[-1]
        frames = max(f1 - f0, 1)
        cpu = {name: 1e3 * (c1[name] - c0[name]) / frames for name in c0}
        return (f1 - f0) / ((t1 - t0) / NS_PER_S), cpu, f1 - f0


def run_mode(
    mode: str,
    frames: list[StereoFrame],
    config: Path,
    *,
    seconds: float,
    fps: float,
    fifo: int | None,
) -> dict[str, object]:
    """One run of ``seconds`` in ``mode`` (``process`` or ``thread``); its figures."""
    clock = MonotonicClock()
    cfg = load_robot_config(config, environ={})
    camera = PacedCamera(frames, clock, fps)
    runtime = build_runtime(cfg, clock, localization=mode, realtime_priority=fifo, source=camera)
    done_late, _ = time_control_step(runtime, clock)
    loop = runtime.localization
    loop.select, ok, select_cpu, reasons = count_selector(loop.select)
    localizer = loop.localizer
    worker = localizer if isinstance(localizer, ProcessLocalizer) else None
    pids = {}
    if worker is not None:  # the front-end and the map process (older workers: one process)
        two = getattr(worker, "pids", None)
        named = [("worker process", worker.pid)]
        if two is not None:
            named = list(zip(("front-end process", "map process"), two, strict=True))
        for name, pid in named:
            if pid is not None:
                pids[name] = pid
    parts = None if worker is None else LatencyParts(worker, clock)
    sampler = Sampler(clock, lambda: loop.frames_localized, pids)
    load_before = os.getloadavg()
    summary = runtime.run(duration_s=seconds, status_period_s=0.5, on_status=sampler)
    end_ns = clock.now_ns()
    wall_hz, process_cpu_ms, counted = sampler.rates()
    exposed = camera.exposed(end_ns)
    localized = loop.frames_localized
    stages: dict[str, float] = {}
    stats = getattr(worker, "stats", None)  # None: a worker without stage figures
    if worker is not None and stats is not None:
        for name, ns in stats.stage_cpu_ns.items():
            stages[name] = ns / max(worker.frames, 1) / 1e6
        stages["transfer"] = float(np.mean(stats.transfer_cpu_ns)) / 1e6
    stages["selector"] = float(np.mean(select_cpu)) / 1e6 if select_cpu else math.nan
    return {
        "mode": mode + ("" if fifo is None else f"+fifo{fifo}"),
        "fps": fps,
        "seconds": seconds,
        "frames_exposed": exposed,
        "frames_read": camera.read_count,
        "frames_localized": localized,
        "frames_dropped": exposed - localized,
        "frames_skipped": loop.frames_skipped,
        "ok_per_map": ok,
        "not_ok_reasons": {f"{m}: {r}": n for (m, r), n in sorted(reasons.items())},
        "wall_hz": wall_hz,
        "frames_counted": counted,
        "stage_cpu_ms_per_frame": stages,
        "process_cpu_ms_per_frame": process_cpu_ms,
        "reloc_granted": stats.reloc_granted if stats else None,
        "reloc_deferred": stats.reloc_deferred if stats else None,
        "reloc_skipped": getattr(stats, "reloc_skipped", None),
        "latency_ms": percentiles_ms(loop.latency_ns),
        "stamp_to_submit_ms": percentiles_ms(parts.to_submit_ns if parts else []),
        "submit_to_collect_ms": percentiles_ms(parts.to_collect_ns if parts else []),
        "command_lateness_ms": percentiles_ms(done_late),
        "cycles": summary.cycles,
        "ended": summary.reason,
        "load_before": [round(x, 2) for x in load_before],
        "load_after": [round(x, 2) for x in os.getloadavg()],
    }


def _p50_p99(figures: object) -> str:
    assert isinstance(figures, dict)
    return f"{figures.get('p50', math.nan):.1f}/{figures.get('p99', math.nan):.1f} ms"


def report(result: dict[str, object]) -> str:
    """The figures of one mode as a few lines."""
    stages = result["stage_cpu_ms_per_frame"]
    ok = result["ok_per_map"]
    lat = result["latency_ms"]
    late = result["command_lateness_ms"]
    assert isinstance(stages, dict) and isinstance(ok, dict)
    assert isinstance(lat, dict) and isinstance(late, dict)
    stage_text = "  ".join(f"{k} {v:.1f}" for k, v in stages.items())
    ok_text = "  ".join(f"{k} {v}" for k, v in sorted(ok.items()))
    reasons = result["not_ok_reasons"]
    assert isinstance(reasons, dict)
    reason_text = "".join(f"\n    {v} {k}" for k, v in reasons.items())
    processes = result["process_cpu_ms_per_frame"]
    assert isinstance(processes, dict)
    process_text = "  ".join(f"{k} {v:.1f}" for k, v in processes.items())
    return "\n".join(
        [
            f"{result['mode']} {result['camera_mode']}: {result['fps']:g} fps for "
            f"{result['seconds']:.1f} s | frames "
            f"exposed {result['frames_exposed']} read {result['frames_read']} localized "
            f"{result['frames_localized']} dropped {result['frames_dropped']} (skipped by the loop "
            f"{result['frames_skipped']}) | wall "
            f"{result['wall_hz']:.2f} Hz",
            f"  OK per map: {ok_text}",
            f"  not OK: {reason_text}",
            f"  CPU ms/frame: {stage_text}",
            f"  CPU ms/frame by process: {process_text}",
            f"  relocalizations granted {result['reloc_granted']} deferred "
            f"{result['reloc_deferred']}; lost maps skipped a frame (newer one waiting) "
            f"{result['reloc_skipped']}",
            f"  latency stamp->selector step p50 {lat.get('p50', math.nan):.1f} p99 "
            f"{lat.get('p99', math.nan):.1f} max {lat.get('max', math.nan):.1f} ms | "
            f"control command lateness p50 {late.get('p50', math.nan):.2f} p99 "
            f"{late.get('p99', math.nan):.2f} max {late.get('max', math.nan):.2f} ms",
            f"  of which stamp->submitted p50/p99 {_p50_p99(result['stamp_to_submit_ms'])}, "
            f"submitted->estimates collected p50/p99 {_p50_p99(result['submit_to_collect_ms'])}",
            f"  load {result['load_before'][0]:.2f} -> {result['load_after'][0]:.2f}",  # type: ignore[index]
        ]
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--fps", type=float, default=15.0, help="camera frame rate")
    parser.add_argument("--mode", choices=sorted(MODES), default="hd720", help="camera mode")
    parser.add_argument("--maps", type=int, choices=(1, 2, 3, 4), default=4, help="map1..mapN")
    parser.add_argument("--modes", default="process", help="process and/or thread")
    parser.add_argument("--fifo", type=int, default=None, help="SCHED_FIFO priority of control")
    parser.add_argument(
        "--cache", type=Path, default=None, help="maps (default /tmp/robotstack-bench-MODE-maps)"
    )
    parser.add_argument("--json", type=Path, default=None, help="Also write the figures here.")
    args = parser.parse_args()
    if not (KITTI_DIR / "calib.txt").is_file():
        raise SystemExit(f"KITTI frames not found at {KITTI_DIR}")
    cv2.setNumThreads(1)
    cache = args.cache or Path(f"/tmp/robotstack-bench-{args.mode}-maps")
    frames = resized_frames(args.mode)
    build_maps(frames, cache, N_FEATURES[args.mode])
    config = write_robot_file(cache, list(MAPS)[: args.maps])
    features = N_FEATURES[args.mode]
    config.write_text(config.read_text() + f"[frontend]\nn_features = {features}\n")
    results = []
    for mode in args.modes.split(","):
        result = run_mode(mode, frames, config, seconds=args.seconds, fps=args.fps, fifo=args.fifo)
        result["camera_mode"] = f"{args.mode} x{args.maps} maps"
        print(report(result), flush=True)
        results.append(result)
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
