"""The navigation runtime's 50 Hz control loop while four visual localizers run at full rate.

Run: ``.venv/bin/python benchmarks/runtime_jitter.py [--seconds 20] [--modes idle,thread,process]
[--fifo 10] [--record]``.

The whole runtime runs as ``robotstack navigate`` runs it (control thread, camera thread, Joy Unit
simulator peer on a virtual bus, wheel odometry, selector, follower, smoother, supervisor), on a
real monotonic clock. Four maps are built from the KITTI frames in
``../shared/data/kitti-stereo-seq2`` (frames 0::2, 1::2, 0::3, 1::3 at their ground-truth poses,
cached under ``--cache``); the camera replays the 51 frames round and round, each stamped when it
is read, as fast as localization takes them (full rate). The route lies far from the replayed
drive, so the follower reports ``off_route`` each cycle and the run lasts the whole duration
(on the maps' own keyframe line the replayed drive reaches the goal within two laps and the run
ends). Modes:

- ``idle``: no frames (the machine's own scheduling noise under the same runtime);
- ``thread``: front end + four localizers in the camera thread (shared GIL);
- ``process``: the same in a worker process, frames through shared memory.

``--record`` records the run as ``robotstack navigate --record`` does (MCAP file, every image
JPEG-encoded) and adds an HD720 (1280x720) image stream at 15 Hz, the ZED2's recording mode: a
thread at the camera thread's priority hands the KITTI images, resized to 1280x720, to the
runtime's recording path exactly as the camera thread hands over its frames (the replayed
KITTI frames are localized and recorded at the localization rate besides).

Figures per mode: control-loop lateness (wake-up minus deadline), command lateness (the end of
the control step, with its CAN frames sent, minus the deadline), the control step's CPU time
(the control thread's own, so what the step costs however loaded the machine is) and period jitter
(|tick period - 20 ms|), p50/p99/max in ms, localization frames/s, images recorded and dropped,
and the load average before and after (the machine is shared: compare modes of one invocation
only).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable
from pathlib import Path

import cv2
import numpy as np

from robotstack.clock import Clock, MonotonicClock, WallClock
from robotstack.datasets.kitti import KittiSource, read_kitti_ground_truth
from robotstack.drivers.joyunit.realtime import set_fifo_priority
from robotstack.drivers.joyunit.virtual import unique_channel
from robotstack.evaluation import to_matrices
from robotstack.localizers.visual.frontend import FrontEnd
from robotstack.localizers.visual.mapfile import save_map
from robotstack.localizers.visual.model import default_camera_mount
from robotstack.localizers.visual.posed_map import map_from_posed_frames
from robotstack.runtime.assembly import build_runtime
from robotstack.runtime.navigation import NavigationRuntime
from robotstack.runtime.navigator import NavCommand
from robotstack.runtime.recorder import McapRecorder
from robotstack.runtime.records import ImageRecord
from robotstack.runtime.robot_config import load_robot_config
from robotstack.runtime.run_status import percentiles_ms
from robotstack.stereo import StereoCalibration, StereoFrame

KITTI_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "kitti-stereo-seq2"
SUBSETS = {"map1": (0, 2), "map2": (1, 2), "map3": (0, 3), "map4": (1, 3)}
MOUNT = default_camera_mount(0.0)
#: The recorded image stream of ``--record``: ZED2 HD720 at 15 Hz.
RECORD_SIZE = (1280, 720)
RECORD_HZ = 15.0


def load_frames() -> list[StereoFrame]:
    """All KITTI frames, rectified, in memory."""
    source = KittiSource(KITTI_DIR)
    frames = []
    while (frame := source.read()) is not None:
        frames.append(frame)
    return frames


def build_maps(frames: list[StereoFrame], cache: Path) -> None:
    """Four maps from frame subsets at ground-truth poses (map frame = first base_link)."""
    if all((cache / f"{name}.map").is_file() for name in SUBSETS):
        return
    cache.mkdir(parents=True, exist_ok=True)
    front_end = FrontEnd()
    features = [front_end.extract(frame) for frame in frames]
    gt = read_kitti_ground_truth(KITTI_DIR)
    assert gt is not None
    T_world_cam = to_matrices(gt)
    T_map_cam = MOUNT @ np.linalg.inv(T_world_cam[0]) @ T_world_cam
    for name, (start, step) in SUBSETS.items():
        visual_map = map_from_posed_frames(
            features[start::step], list(T_map_cam[start::step]), T_base_cam=MOUNT, condition=name
        )
        save_map(visual_map, cache / f"{name}.map")


class LoopSource:
    """The frames round and round, each stamped with the clock when read (``frames=[]``: no
    frame ever, ``read`` waits until closed)."""

    def __init__(self, frames: list[StereoFrame], clock: Clock) -> None:
        self._frames = frames
        self._clock = clock
        self._sequence = 0
        self._closed = threading.Event()
        self.calibration: StereoCalibration = frames[0].calibration if frames else None  # type: ignore[assignment]

    def read(self) -> StereoFrame | None:
        if not self._frames:
            self._closed.wait()
            return None
        if self._closed.is_set():
            return None
        frame = self._frames[self._sequence % len(self._frames)]
        self._sequence += 1
        return StereoFrame(
            self._clock.now_ns(),
            frame.left,
            frame.right,
            frame.calibration,
            self._sequence,
            frame.stamp_ns,
        )

    def close(self) -> None:
        self._closed.set()


def hd720_frames(frames: list[StereoFrame]) -> list[StereoFrame]:
    """The KITTI frames resized to 1280x720 (intrinsics scaled alike), for the recorded stream."""
    width, height = RECORD_SIZE
    out = []
    for frame in frames:
        c = frame.calibration
        sx, sy = width / c.width, height / c.height
        calibration = StereoCalibration(
            width, height, c.fx * sx, c.fy * sy, c.cx * sx, c.cy * sy, c.baseline_m
        )
        left = np.asarray(cv2.resize(frame.left, RECORD_SIZE), dtype=np.uint8)
        right = np.asarray(cv2.resize(frame.right, RECORD_SIZE), dtype=np.uint8)
        out.append(StereoFrame(frame.stamp_ns, left, right, calibration, frame.sequence))
    return out


class ImageStream:
    """A thread that records ``frames`` round and round at ``rate_hz`` with ``record`` (SCHED_FIFO
    ``priority`` when given), each restamped with ``clock`` when handed over."""

    def __init__(
        self,
        frames: list[StereoFrame],
        record: Callable[[StereoFrame], None],
        clock: Clock,
        rate_hz: float,
        priority: int | None,
    ) -> None:
        self._frames = frames
        self._record = record
        self._clock = clock
        self._period_s = 1.0 / rate_hz
        self._priority = priority
        self._stop = threading.Event()
        self.handed = 0
        self._thread = threading.Thread(target=self._main, name="bench-images", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()

    def _main(self) -> None:
        if self._priority is not None:
            set_fifo_priority(self._priority)
        next_s = time.monotonic()
        while not self._stop.is_set():
            frame = self._frames[self.handed % len(self._frames)]
            self._record(
                StereoFrame(
                    self._clock.now_ns(), frame.left, frame.right, frame.calibration, self.handed
                )
            )
            self.handed += 1
            next_s += self._period_s
            self._stop.wait(max(0.0, next_s - time.monotonic()))


def time_control_step(runtime: NavigationRuntime, clock: Clock) -> tuple[list[int], list[int]]:
    """Wrap the runtime's control step: the returned lists get, per cycle, the end of the step
    minus its deadline (ns: the wake-up lateness plus the step's own time) and the CPU time the
    control thread spent in the step (ns: what the step costs, whatever else the machine runs)."""
    done_late: list[int] = []
    step_cpu: list[int] = []
    control = runtime.control
    step = control.step

    def timed(now_ns: int) -> NavCommand:
        cpu_ns = time.thread_time_ns()
        result = step(now_ns)
        step_cpu.append(time.thread_time_ns() - cpu_ns)
        done_late.append(clock.now_ns() - now_ns + control.lateness_ns[-1])
        return result

    control.step = timed  # type: ignore[method-assign]
    return done_late, step_cpu


def write_config(cache: Path, names: Iterable[str] = tuple(SUBSETS)) -> Path:
    """A robot file: simulator peer on a virtual bus, wheel odometry, the maps ``names``
    (``cache/<name>.map``; the four of :data:`SUBSETS` by default), a route away from the
    drive."""
    maps = "".join(
        f'[[localizer]]\nplugin = "visual-sparse-map"\nname = "{name}"\nframe = "map"\n'
        f'map = "{name}.map"\n\n'
        for name in names
    )
    route = cache / "bench-route.csv"
    route.write_text("x,y\n1000,1000\n1100,1000\n")
    path = cache / "bench-robot.toml"
    path.write_text(
        f"""[robot]
name = "bench"
[can]
interface = "virtual"
channel = "{unique_channel("bench")}"
simulator = true
[camera]
source = "kitti:{KITTI_DIR}"
[[localizer]]
plugin = "wheel-odometry"
name = "wheel-odometry"

{maps}[selector]
window = 5
[route]
file = "bench-route.csv"
[control]
rate_hz = 50.0
max_pose_age_s = 1.0
"""
    )
    return path


def run_mode(
    mode: str,
    frames: list[StereoFrame],
    config: Path,
    *,
    seconds: float,
    fifo: int | None,
    recorded: list[StereoFrame] | None,
) -> dict[str, object]:
    """One run of ``seconds``; the figures of the mode (``recorded``: the HD720 stream of
    ``--record``, ``None`` for no recording)."""
    clock = MonotonicClock()
    cfg = load_robot_config(config, environ={})
    source = LoopSource([] if mode == "idle" else frames, clock)
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="robotstack-bench-") as tmp:
        recorder = (
            McapRecorder(Path(tmp) / "run.mcap", clock=clock, wall_clock=WallClock(), image_every=1)
            if recorded is not None
            else None
        )
        runtime = build_runtime(
            cfg,
            clock,
            recorder=recorder,
            localization="process" if mode == "process" else "thread",
            realtime_priority=fifo,
            source=source,
        )
        done_late, step_cpu = time_control_step(runtime, clock)
        stream = None
        if recorded is not None:
            camera_priority = None if fifo is None else max(1, fifo - 1)
            recording = runtime.recording
            assert recording is not None
            stream = ImageStream(
                recorded,
                lambda f: recording.record(ImageRecord(f.stamp_ns, f)),
                clock,
                RECORD_HZ,
                camera_priority,
            )
            stream.start()
        try:
            summary = runtime.run(duration_s=seconds, status_period_s=0.5)
        finally:
            if stream is not None:
                stream.stop()
        images = recorder.counts.get("/camera/left/compressed", 0) if recorder else 0
    load_after = os.getloadavg()
    ticks = np.array(runtime.drive.driver.tick_stamps_ns, dtype=np.int64)
    jitter_ns = np.abs(np.diff(ticks) - runtime.control.period_ns)
    return {
        "mode": mode + ("" if fifo is None else f"+fifo{fifo}") + ("+record" if recorded else ""),
        "switch_interval_s": sys.getswitchinterval(),
        "lateness_ms": percentiles_ms(runtime.control.lateness_ns),
        "command_lateness_ms": percentiles_ms(done_late),
        "step_cpu_ms": percentiles_ms(step_cpu),
        "period_jitter_ms": percentiles_ms(jitter_ns.tolist()),
        "images_recorded": images,
        "images_streamed": stream.handed if stream is not None else 0,
        "recording_drops": summary.recording_drops,
        "cycles": summary.cycles,
        "ended": summary.reason,
        "frames_per_s": summary.frames / seconds,
        "faults": summary.faults,
        "load_before": [round(x, 2) for x in load_before],
        "load_after": [round(x, 2) for x in load_after],
    }


def line(result: dict[str, object]) -> str:
    late = result["lateness_ms"]
    done = result["command_lateness_ms"]
    jit = result["period_jitter_ms"]
    cpu = result["step_cpu_ms"]
    assert isinstance(late, dict) and isinstance(done, dict) and isinstance(jit, dict)
    assert isinstance(cpu, dict)
    return (
        f"{result['mode']:22s} lateness p50 {late['p50']:6.2f} p99 {late['p99']:6.2f} "
        f"max {late['max']:7.2f} ms | command p50 {done['p50']:6.2f} p99 {done['p99']:6.2f} "
        f"max {done['max']:7.2f} ms | step CPU p50 {cpu['p50']:5.2f} p99 {cpu['p99']:5.2f} "
        f"max {cpu['max']:6.2f} ms | period jitter p50 {jit['p50']:6.2f} p99 {jit['p99']:6.2f} "
        f"max {jit['max']:7.2f} ms | loc {result['frames_per_s']:5.2f} frames/s (x4 maps) | "
        f"images {result['images_recorded']} (streamed {result['images_streamed']}, dropped "
        f"{result['recording_drops'] or 0}) | "
        f"load {result['load_before'][0]:.2f} -> {result['load_after'][0]:.2f}"  # type: ignore[index]
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--modes", default="idle,thread,process")
    parser.add_argument("--fifo", type=int, default=None, help="SCHED_FIFO priority of control")
    parser.add_argument(
        "--switch-interval", type=float, default=None, help="sys.setswitchinterval (s)"
    )
    parser.add_argument(
        "--record", action="store_true", help="Record to MCAP with an HD720 15 Hz image stream."
    )
    parser.add_argument("--cache", type=Path, default=Path("/tmp/robotstack-bench-kitti-maps"))
    parser.add_argument("--json", type=Path, default=None, help="Also write the figures here.")
    args = parser.parse_args()
    if not (KITTI_DIR / "calib.txt").is_file():
        raise SystemExit(f"KITTI frames not found at {KITTI_DIR}")
    if args.switch_interval is not None:
        sys.setswitchinterval(args.switch_interval)
    frames = load_frames()
    build_maps(frames, args.cache)
    config = write_config(args.cache)
    recorded = hd720_frames(frames) if args.record else None
    results = []
    for mode in args.modes.split(","):
        result = run_mode(
            mode, frames, config, seconds=args.seconds, fifo=args.fifo, recorded=recorded
        )
        print(line(result), flush=True)
        results.append(result)
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
