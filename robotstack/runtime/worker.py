"""Localization in worker processes, so the front end and the map localizers do not share the
control loop's GIL, nor each other's.

Two spawned processes (so they start clean) build their parts of the pipeline from the robot
description's ``[[localizer]]`` specs, front end and camera mount, passed as plain data: the
front-end process only the derivers (:meth:`LocalizationPipeline.derive`: ORB, stereo
matching), the map process the map localizers. Each frame's two images go through a
:class:`multiprocessing.shared_memory.SharedMemory` block of the parent; a pipe carries the
small header (stamp, sequence, calibration) to the front end, a second pipe the derived inputs
(the features, as the pipe pickles them: between these processes only, never from a file) to
the map process, a third the estimates (plain tuples) back. Two frames are in flight
(:meth:`ProcessLocalizer.submit`, :meth:`ProcessLocalizer.collect`), each in its own block
(reused only after its estimates were collected): the front end of the newer frame runs on one
core while the maps of the older one run on the other. In the map process the maps that track
run first and their estimates go back at once; the lost maps run after that, with a per-frame
relocalization budget (:mod:`robotstack.runtime.reloc_budget`), and only while no newer frame
waits for the tracking maps (:func:`relocalize_when_idle`), and are LOST for that frame's
selector step (:func:`relocalizing`). :meth:`ProcessLocalizer.localize` (one frame, waiting for
its estimates) remains for callers that want no overlap. The camera thread waits, never the
control loop. A worker that dies, refuses or does not answer within ``reply_timeout_s`` raises
:class:`LocalizationWorkerError`; the runtime then stops the chair.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import multiprocessing as mp
import os
import time
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from multiprocessing.shared_memory import SharedMemory
from pathlib import Path
from typing import Any

import numpy as np

from robotstack.clock import MonotonicClock
from robotstack.errors import RobotstackError
from robotstack.estimate import PoseEstimate, Status
from robotstack.geometry import Pose2D
from robotstack.localizer_contract import (
    STEREO_FRAME,
    LocalizerContext,
    LocalizerKind,
    LocalizerSpec,
)
from robotstack.plugins import PluginManager
from robotstack.runtime.blas import single_threaded_blas
from robotstack.runtime.pipeline import DerivedInputs, LocalizationPipeline
from robotstack.runtime.reloc_budget import RELOC_PER_FRAME, IdleGate
from robotstack.runtime.robot_config import RobotConfig
from robotstack.stereo import StereoCalibration, StereoFrame

#: How long (s) the worker may take to load its maps.
START_TIMEOUT_S = 300.0
#: Default time (s) the worker may take for one frame.
REPLY_TIMEOUT_S = 30.0
#: Frames in flight by default: the front end of one overlaps the map localizers of the other.
PIPELINE_DEPTH = 2

EstimateTuple = tuple[
    int,
    str,
    str,
    str,
    tuple[float, float, float] | None,
    list[float] | None,
    float | None,
    str | None,
]


class LocalizationWorkerError(RobotstackError):
    """The localization worker failed, refused to start or stopped answering."""


def worker_payload(
    cfg: RobotConfig,
    plugin_modules: Mapping[str, str] | None = None,
    realtime_priority: int | None = None,
    names: Collection[str] | None = None,
) -> dict[str, Any]:
    """The plain data a worker builds its pipeline from (no objects of ours cross over).
    ``plugin_modules`` (name → module) replace the built-in plugin modules when given;
    ``realtime_priority``: the worker's SCHED_FIFO priority, or None; ``names``: the
    ``[[localizer]]`` entries it runs (all when None)."""
    mount = cfg.camera.mount
    return {
        "realtime_priority": realtime_priority,
        "plugin_modules": None if plugin_modules is None else dict(plugin_modules),
        "specs": [
            {
                "name": s.name,
                "plugin": s.plugin,
                "options": dict(s.options),
                "base_dir": str(s.base_dir),
                "source": s.source,
            }
            for s in cfg.localizers
            if names is None or s.name in names
        ],
        "frontend": dataclasses.asdict(cfg.frontend),
        "camera_mount": None if mount is None else mount.T_base_cam().tolist(),
    }


def _pipeline_from_payload(
    payload: Mapping[str, Any], *, derive_only: bool = False
) -> LocalizationPipeline:
    specs = [
        LocalizerSpec(
            name=s["name"],
            plugin=s["plugin"],
            options=s["options"],
            base_dir=Path(s["base_dir"]),
            source=s["source"],
        )
        for s in payload["specs"]
    ]
    resources: dict[str, object] = {"visual_frontend": dict(payload["frontend"])}
    if payload["camera_mount"] is not None:
        resources["camera_mount"] = np.array(payload["camera_mount"], dtype=np.float64)
    context = LocalizerContext(clock=MonotonicClock(), resources=resources)
    modules = payload["plugin_modules"]
    manager = PluginManager() if modules is None else PluginManager(builtins=modules)
    return LocalizationPipeline(
        manager=manager,
        specs=specs,
        context=context,
        reloc_per_frame=RELOC_PER_FRAME,
        stage_timer=time.thread_time_ns,
        derive_only=derive_only,
    )


def _as_tuple(estimate: PoseEstimate) -> EstimateTuple:
    pose = estimate.pose
    cov = estimate.covariance
    return (
        estimate.stamp_ns,
        estimate.source,
        estimate.frame,
        estimate.status.value,
        None if pose is None else (pose.x, pose.y, pose.yaw),
        None if cov is None else np.asarray(cov, dtype=np.float64).ravel().tolist(),
        estimate.quality,
        estimate.error,
    )


def _from_tuple(item: EstimateTuple) -> PoseEstimate:
    stamp_ns, source, frame, status, pose, cov, quality, error = item
    covariance = None if cov is None else np.array(cov, dtype=np.float64).reshape(3, 3)
    return PoseEstimate(
        stamp_ns,
        source,
        frame,
        Status(status),
        None if pose is None else Pose2D(*pose),
        covariance,
        quality,
        error,
    )


def lost_maps(pipeline: LocalizationPipeline) -> list[str]:
    """The map localizers whose last estimate was not OK (none yet: not lost)."""
    return [
        name
        for name, loc in pipeline.localizers.items()
        if loc.kind is LocalizerKind.MAP
        and loc.last_estimate is not None
        and not loc.last_estimate.ok
    ]


def tracking_first(pipeline: LocalizationPipeline, lost: Collection[str]) -> list[str]:
    """The localizers that run before a frame's estimates are sent: all but the ``lost``."""
    return [name for name in pipeline.localizers if name not in lost]


def relocalizing(
    pipeline: LocalizationPipeline, lost: Collection[str], stamp_ns: int
) -> dict[str, PoseEstimate]:
    """What the selector gets at ``stamp_ns`` for each ``lost`` map: LOST, since the map runs
    (and may relocalize) only after the estimates are sent; a relocalized map counts from the
    next frame, when it tracks."""
    estimates = {}
    for name in lost:
        localizer = pipeline.localizers[name]
        last = localizer.last_estimate
        reason = last.error if last is not None and last.error else "lost"
        estimates[name] = PoseEstimate.lost(
            stamp_ns, name, localizer.frame, f"relocalizing after this frame's step ({reason})"
        )
    return estimates


def relocalize_when_idle(
    pipeline: LocalizationPipeline,
    stamp_ns: int,
    derived: DerivedInputs,
    lost: Collection[str],
    gate: IdleGate,
    *,
    newer_waiting: Callable[[], bool],
) -> dict[str, PoseEstimate]:
    """Run the ``lost`` maps on the ``derived`` inputs of the frame stamped ``stamp_ns`` (ns),
    one at a time, each only when ``gate`` allows it given ``newer_waiting()`` (asked before each
    map: is a newer frame waiting for the tracking maps?); the estimates of the maps that ran
    (the selector has had this frame's LOST ones already)."""
    estimates: dict[str, PoseEstimate] = {}
    for name in lost:
        if gate.allow(name, stamp_ns, newer_waiting=newer_waiting()):
            estimates.update(pipeline.localize(stamp_ns, derived, names=[name]))
    return estimates


def _frame_from(blocks: dict[str, SharedMemory], header: tuple[Any, ...]) -> StereoFrame:
    """The frame a header names, its images in the parent's shared-memory block (mapped once
    per block; the parent owns and unlinks them, the mappings close with the process)."""
    name, shape, stamp_ns, sequence, calibration, original_ns = header
    if name not in blocks:
        blocks[name] = SharedMemory(name=name)
    images = np.ndarray((2, *shape), dtype=np.uint8, buffer=blocks[name].buf)
    return StereoFrame(
        stamp_ns=stamp_ns,
        left=images[0],
        right=images[1],
        calibration=StereoCalibration(**calibration),
        sequence=sequence,
        original_stamp_ns=original_ns,
    )


def _start(payload: Mapping[str, Any], *, derive_only: bool) -> LocalizationPipeline:
    single_threaded_blas()
    priority = payload["realtime_priority"]
    if priority is not None:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    return _pipeline_from_payload(payload, derive_only=derive_only)


def front_end_main(frames: Connection, maps: Connection, payload: dict[str, Any]) -> None:
    """The front-end process: each frame (header from the parent, images in shared memory)
    through the derivers, the derived inputs on to the map process; a ``stop`` is passed on."""
    try:
        pipeline = _start(payload, derive_only=True)
    except Exception as exc:  # reported through the map process, which refuses to start
        maps.send(("error", f"front end: {type(exc).__name__}: {exc}"))
        return
    maps.send(("ready", None))
    blocks: dict[str, SharedMemory] = {}
    while True:
        try:
            message = frames.recv()
        except EOFError:
            return
        if message[0] == "stop":
            maps.send(("stop",))
            return
        header = message[1:]
        try:
            derived = pipeline.derive({STEREO_FRAME: _frame_from(blocks, header)})
            crossing = {k: v for k, v in derived.available.items() if k != STEREO_FRAME}
            reply: tuple[Any, ...] = ("frame", header, crossing, dict(derived.failed))
            reply += (dict(pipeline.stage_ns),)
        except Exception as exc:  # reported with this frame's reply
            reply = ("error", f"front end: {type(exc).__name__}: {exc}")
        try:
            maps.send(reply)
        except OSError:  # the map process is gone: the parent sees its pipe close
            return


def maps_main(front: Connection, results: Connection, payload: dict[str, Any]) -> None:
    """The map process: build the map localizers, then localize each frame the front-end
    process derived and send the estimates to the parent; the lost maps run after that."""
    try:
        pipeline = _start(payload, derive_only=False)
        kind, detail = front.recv()
    except Exception as exc:  # reported to the parent, which refuses to start
        results.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    if kind != "ready":
        results.send(("error", detail))
        return
    results.send(("ready", None))
    blocks: dict[str, SharedMemory] = {}
    budget = pipeline.reloc_budget
    gate = IdleGate()
    while True:
        try:
            message = front.recv()
        except EOFError:
            results.send(("error", "the front-end process ended"))
            return
        if message[0] == "stop":
            return
        if message[0] == "error":
            results.send(message)
            continue
        _, header, crossing, failed, front_ns = message
        stamp_ns = header[2]
        derived = DerivedInputs({STEREO_FRAME: _frame_from(blocks, header), **crossing}, failed)
        lost = lost_maps(pipeline)
        tracking = tracking_first(pipeline, lost)
        if budget is not None:
            budget.exempt = frozenset(tracking)
        try:
            estimates = pipeline.localize(stamp_ns, derived, names=tracking)
            estimates.update(relocalizing(pipeline, lost, stamp_ns))
        except Exception as exc:  # isolation: the parent stops the chair on this reply
            results.send(("error", f"{type(exc).__name__}: {exc}"))
            continue
        results.send(
            (
                "result",
                (
                    stamp_ns,
                    [(name, _as_tuple(e)) for name, e in estimates.items()],
                    {**front_ns, **pipeline.stage_ns},
                    (0, 0) if budget is None else (budget.granted, budget.deferred),
                    gate.skipped,
                ),
            )
        )
        try:  # the lost maps relocalize while the parent runs this frame's selector step
            relocalize_when_idle(pipeline, stamp_ns, derived, lost, gate, newer_waiting=front.poll)
        except Exception as exc:  # isolation: the parent stops the chair on this reply
            results.send(("error", f"{type(exc).__name__}: {exc}"))
        del derived


@dataclass
class WorkerStats:
    """What the parent measured of the frames' way and what the worker reported.

    ``transfer_cpu_ns``: the parent's CPU time per frame to copy both images into shared memory
    and send the header; ``stage_cpu_ns``: the worker's CPU time (ns) per deriver and localizer
    name, summed over all frames; ``reloc_granted``/``reloc_deferred``: the worker's
    relocalization budget (:mod:`robotstack.runtime.reloc_budget`); ``reloc_skipped``: frames a
    lost map did not run because a newer frame was waiting (:class:`IdleGate`)."""

    transfer_cpu_ns: list[int] = field(default_factory=list)
    stage_cpu_ns: dict[str, int] = field(default_factory=dict)
    reloc_granted: int = 0
    reloc_deferred: int = 0
    reloc_skipped: int = 0


class ProcessLocalizer:
    """A :class:`~robotstack.runtime.localization_loop.PipelinedLocalizer` backed by the
    front-end and the map process (see the module docstring). Blocks until the maps are loaded.
    ``plugin_modules`` replace the worker's built-in plugin modules (name → module; entry
    points load as usual); ``names`` selects the ``[[localizer]]`` entries it runs (all when
    None); ``realtime_priority`` runs both processes SCHED_FIFO (1-99);
    ``reply_timeout_s`` bounds one frame's localization; ``depth``: frames in flight at most
    (:meth:`submit`/:meth:`collect`; 2: the front end of a frame overlaps the maps of the one
    before, each frame in its own shared-memory block)."""

    def __init__(
        self,
        cfg: RobotConfig,
        *,
        plugin_modules: Mapping[str, str] | None = None,
        names: Collection[str] | None = None,
        realtime_priority: int | None = None,
        reply_timeout_s: float = REPLY_TIMEOUT_S,
        depth: int = PIPELINE_DEPTH,
    ) -> None:
        if depth < 1:
            raise ValueError(f"depth must be >= 1, got {depth}")
        context = mp.get_context("spawn")
        payload = worker_payload(cfg, plugin_modules, realtime_priority, names)
        frames_in, self._frames = context.Pipe(duplex=False)
        link_in, link_out = context.Pipe(duplex=False)
        self._results, results_out = context.Pipe(duplex=False)
        self._front = context.Process(
            target=front_end_main,
            args=(frames_in, link_out, payload),
            name="robotstack-front-end",
            daemon=True,
        )
        self._process = context.Process(
            target=maps_main,
            args=(link_in, results_out, payload),
            name="robotstack-maps",
            daemon=True,
        )
        self._front.start()
        self._process.start()
        for child_end in (frames_in, link_in, link_out, results_out):
            child_end.close()
        self._reply_timeout_s = reply_timeout_s
        self.depth = depth
        self._blocks: list[SharedMemory | None] = [None] * depth
        self._submitted = 0
        self._in_flight: collections.deque[int] = collections.deque()
        self._closed = False
        self.frames = 0
        self.stats = WorkerStats()
        try:
            kind, detail = self._receive(START_TIMEOUT_S)
        except LocalizationWorkerError:
            self.close()
            raise
        if kind != "ready":
            self.close()
            raise LocalizationWorkerError(f"localization worker refused to start: {detail}")

    @property
    def pid(self) -> int | None:
        """The map process's id (it answers the frames)."""
        return self._process.pid

    @property
    def pids(self) -> tuple[int | None, int | None]:
        """The front-end and the map process's ids."""
        return self._front.pid, self._process.pid

    @property
    def in_flight(self) -> int:
        """Frames submitted whose estimates have not been collected."""
        return len(self._in_flight)

    def _receive(self, timeout_s: float) -> tuple[str, Any]:
        try:
            ready = self._results.poll(timeout_s)
            if not ready:
                raise LocalizationWorkerError(
                    f"localization worker did not answer within {timeout_s:g} s"
                )
            kind, detail = self._results.recv()
        except (EOFError, OSError) as exc:
            raise self._ended(exc) from exc
        return str(kind), detail

    def _ended(self, exc: BaseException) -> LocalizationWorkerError:
        codes = [self._front.exitcode, self._process.exitcode]  # None: running (or not reaped)
        return LocalizationWorkerError(
            f"localization worker ended (exit codes front end {codes[0]}, maps {codes[1]}): "
            f"{type(exc).__name__}"
        )

    def _block_for(self, slot: int, size: int) -> SharedMemory:
        shm = self._blocks[slot]
        if shm is None or shm.size < size:
            if shm is not None:
                shm.close()
                shm.unlink()
            shm = SharedMemory(create=True, size=size)
            self._blocks[slot] = shm
        return shm

    def submit(self, stamp_ns: int, frame: StereoFrame) -> None:
        """Send ``frame`` (stamp ``stamp_ns``, stack clock) to the worker without waiting;
        at most :attr:`depth` frames may be in flight (a frame's block is reused only after its
        estimates were collected)."""
        if self._closed:
            raise LocalizationWorkerError("localization worker is closed")
        if len(self._in_flight) >= self.depth:
            raise LocalizationWorkerError(f"{self.depth} frames already in flight")
        cpu_ns = time.thread_time_ns()
        shm = self._block_for(self._submitted % self.depth, frame.left.nbytes * 2)
        shape = frame.left.shape
        images = np.ndarray((2, *shape), dtype=np.uint8, buffer=shm.buf)
        images[0] = frame.left
        images[1] = frame.right
        del images
        calibration = {
            f.name: getattr(frame.calibration, f.name)
            for f in dataclasses.fields(frame.calibration)
        }
        try:
            self._frames.send(
                (
                    "frame",
                    shm.name,
                    shape,
                    stamp_ns,
                    frame.sequence,
                    calibration,
                    frame.original_stamp_ns,
                )
            )
        except OSError as exc:
            raise self._ended(exc) from exc
        self.stats.transfer_cpu_ns.append(time.thread_time_ns() - cpu_ns)
        self._submitted += 1
        self._in_flight.append(stamp_ns)

    def collect(self) -> tuple[int, dict[str, PoseEstimate]]:
        """Wait for the oldest frame in flight: its stamp (ns) and every localizer's estimate.
        Raises :class:`LocalizationWorkerError` when nothing is in flight, or the worker failed,
        died or did not answer within ``reply_timeout_s``."""
        if not self._in_flight:
            raise LocalizationWorkerError("no frame in flight")
        kind, detail = self._receive(self._reply_timeout_s)
        expected = self._in_flight.popleft()
        if kind != "result":
            raise LocalizationWorkerError(f"localization worker failed: {detail}")
        stamp_ns, estimates, stage_ns, (granted, deferred), skipped = detail
        if stamp_ns != expected:
            raise LocalizationWorkerError(
                f"localization worker answered frame {stamp_ns} ns, expected {expected} ns"
            )
        self.frames += 1
        stats = self.stats
        stats.stage_cpu_ns = {str(k): int(v) for k, v in stage_ns.items()}
        stats.reloc_granted, stats.reloc_deferred = int(granted), int(deferred)
        stats.reloc_skipped = int(skipped)
        return int(stamp_ns), {str(name): _from_tuple(item) for name, item in estimates}

    def localize(self, stamp_ns: int, frame: StereoFrame) -> Mapping[str, PoseEstimate]:
        """Send ``frame`` to the worker and wait for every localizer's estimate (nothing else
        may be in flight)."""
        if self._in_flight:
            raise LocalizationWorkerError(f"{len(self._in_flight)} frames still in flight")
        self.submit(stamp_ns, frame)
        return self.collect()[1]

    def close(self) -> None:
        """Stop the worker (terminate it if it does not stop) and free the shared memory."""
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(OSError):  # a worker already gone is terminated below
            self._frames.send(("stop",))  # the front end passes it on to the map process
        for process in (self._front, self._process):
            process.join(timeout=5.0)
            if process.is_alive():
                process.terminate()
                process.join(timeout=5.0)
        self._frames.close()
        self._results.close()
        for shm in self._blocks:
            if shm is not None:
                shm.close()
                shm.unlink()
        self._blocks = [None] * self.depth
