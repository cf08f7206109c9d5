"""Localization in a worker process, so the front end and the map localizers do not share the
control loop's GIL.

The worker (spawned, so it starts clean) builds its own pipeline from the robot description's
``[[localizer]]`` specs, front end and camera mount, passed as plain data. Each frame's two
images go through one :class:`multiprocessing.shared_memory.SharedMemory` block; a pipe carries
the small header (stamp, sequence, calibration) one way and the estimates (plain tuples) back.
One frame is in flight at a time: :meth:`ProcessLocalizer.localize` blocks the camera thread
(not the control loop) until the worker answers. A worker that dies, refuses or does not
answer within ``reply_timeout_s`` raises :class:`LocalizationWorkerError`; the runtime then
stops the chair.
"""

from __future__ import annotations

import contextlib
import dataclasses
import multiprocessing as mp
import os
from collections.abc import Collection, Mapping
from multiprocessing.connection import Connection
from multiprocessing.shared_memory import SharedMemory
from pathlib import Path
from typing import Any

import numpy as np

from robotstack.clock import MonotonicClock
from robotstack.errors import RobotstackError
from robotstack.estimate import PoseEstimate, Status
from robotstack.geometry import Pose2D
from robotstack.localizer_contract import STEREO_FRAME, LocalizerContext, LocalizerSpec
from robotstack.plugins import PluginManager
from robotstack.runtime.blas import single_threaded_blas
from robotstack.runtime.pipeline import LocalizationPipeline
from robotstack.runtime.robot_config import RobotConfig
from robotstack.stereo import StereoCalibration, StereoFrame

#: How long (s) the worker may take to load its maps.
START_TIMEOUT_S = 300.0
#: Default time (s) the worker may take for one frame.
REPLY_TIMEOUT_S = 30.0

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


def _pipeline_from_payload(payload: Mapping[str, Any]) -> LocalizationPipeline:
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
    return LocalizationPipeline(manager=manager, specs=specs, context=context)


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


def worker_main(conn: Connection, payload: dict[str, Any]) -> None:
    """The worker process: build the pipeline, then answer frames until told to stop."""
    try:
        single_threaded_blas()
        priority = payload["realtime_priority"]
        if priority is not None:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        pipeline = _pipeline_from_payload(payload)
    except Exception as exc:  # reported to the parent, which refuses to start
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ready", None))
    shm: SharedMemory | None = None
    try:
        while True:
            try:
                message = conn.recv()
            except EOFError:
                return
            if message[0] == "stop":
                return
            _, name, shape, stamp_ns, sequence, calibration, original_ns = message
            if shm is None or shm.name != name:
                if shm is not None:
                    shm.close()
                shm = SharedMemory(name=name)  # the parent owns and unlinks it
            images = np.ndarray((2, *shape), dtype=np.uint8, buffer=shm.buf)
            frame = StereoFrame(
                stamp_ns=stamp_ns,
                left=images[0],
                right=images[1],
                calibration=StereoCalibration(**calibration),
                sequence=sequence,
                original_stamp_ns=original_ns,
            )
            try:
                estimates = pipeline.process(stamp_ns, {STEREO_FRAME: frame})
            except Exception as exc:  # isolation: the parent stops the chair on this reply
                conn.send(("error", f"{type(exc).__name__}: {exc}"))
                continue
            del images, frame
            conn.send(("result", [(name, _as_tuple(e)) for name, e in estimates.items()]))
    finally:
        if shm is not None:
            shm.close()


class ProcessLocalizer:
    """A :class:`~robotstack.runtime.localization_loop.FrameLocalizer` backed by one spawned worker
    process (see the module docstring). Blocks until the worker has loaded its maps.
    ``plugin_modules`` replace the worker's built-in plugin modules (name → module; entry
    points load as usual); ``names`` selects the ``[[localizer]]`` entries it runs (all when
    None); ``realtime_priority`` runs the worker SCHED_FIFO (1-99);
    ``reply_timeout_s`` bounds one frame's localization."""

    def __init__(
        self,
        cfg: RobotConfig,
        *,
        plugin_modules: Mapping[str, str] | None = None,
        names: Collection[str] | None = None,
        realtime_priority: int | None = None,
        reply_timeout_s: float = REPLY_TIMEOUT_S,
    ) -> None:
        context = mp.get_context("spawn")
        self._conn, child = context.Pipe()
        self._process = context.Process(
            target=worker_main,
            args=(child, worker_payload(cfg, plugin_modules, realtime_priority, names)),
            name="robotstack-localization",
            daemon=True,
        )
        self._process.start()
        child.close()
        self._reply_timeout_s = reply_timeout_s
        self._shm: SharedMemory | None = None
        self._closed = False
        self.frames = 0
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
        """The worker's process id."""
        return self._process.pid

    def _receive(self, timeout_s: float) -> tuple[str, Any]:
        try:
            ready = self._conn.poll(timeout_s)
            if not ready:
                raise LocalizationWorkerError(
                    f"localization worker did not answer within {timeout_s:g} s"
                )
            kind, detail = self._conn.recv()
        except (EOFError, OSError) as exc:
            code = self._process.exitcode
            raise LocalizationWorkerError(
                f"localization worker ended (exit code {code}): {type(exc).__name__}"
            ) from exc
        return str(kind), detail

    def _block_for(self, frame: StereoFrame) -> SharedMemory:
        size = frame.left.nbytes * 2
        shm = self._shm
        if shm is None or shm.size < size:
            if shm is not None:
                shm.close()
                shm.unlink()
            shm = SharedMemory(create=True, size=size)
            self._shm = shm
        return shm

    def localize(self, stamp_ns: int, frame: StereoFrame) -> Mapping[str, PoseEstimate]:
        """Send ``frame`` to the worker and wait for every localizer's estimate."""
        if self._closed:
            raise LocalizationWorkerError("localization worker is closed")
        shm = self._block_for(frame)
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
            self._conn.send(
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
            raise LocalizationWorkerError(f"localization worker unreachable: {exc}") from exc
        kind, detail = self._receive(self._reply_timeout_s)
        if kind != "result":
            raise LocalizationWorkerError(f"localization worker failed: {detail}")
        self.frames += 1
        return {str(name): _from_tuple(item) for name, item in detail}

    def close(self) -> None:
        """Stop the worker (terminate it if it does not stop) and free the shared memory."""
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(OSError):  # a worker already gone is terminated below
            self._conn.send(("stop",))
        self._process.join(timeout=5.0)
        if self._process.is_alive():
            self._process.terminate()
            self._process.join(timeout=5.0)
        self._conn.close()
        if self._shm is not None:
            self._shm.close()
            self._shm.unlink()
            self._shm = None
