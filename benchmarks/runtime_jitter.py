"""The navigation runtime's 50 Hz control loop while four visual localizers run at full rate.

Run: ``.venv/bin/python benchmarks/runtime_jitter.py [--seconds 20] [--modes idle,thread,process]
[--fifo 10]``.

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

Figures per mode: control-loop lateness (wake-up minus deadline) and period jitter
(|tick period - 20 ms|), p50/p99/max in ms, localization frames/s, and the load average before
and after (the machine is shared: compare modes of one invocation only).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
from pathlib import Path

import numpy as np

from robotstack.clock import Clock, MonotonicClock
from robotstack.datasets.kitti import KittiSource, read_kitti_ground_truth
from robotstack.drivers.joyunit.virtual import unique_channel
from robotstack.evaluation import to_matrices
from robotstack.localizers.visual.frontend import FrontEnd
from robotstack.localizers.visual.mapfile import save_map
from robotstack.localizers.visual.model import default_camera_mount
from robotstack.localizers.visual.posed_map import map_from_posed_frames
from robotstack.runtime.navigation import build_runtime, lateness_stats
from robotstack.runtime.robot_config import load_robot_config
from robotstack.stereo import StereoCalibration, StereoFrame

KITTI_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "kitti-stereo-seq2"
SUBSETS = {"map1": (0, 2), "map2": (1, 2), "map3": (0, 3), "map4": (1, 3)}
MOUNT = default_camera_mount(0.0)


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


def write_config(cache: Path) -> Path:
    """A robot file: simulator peer on a virtual bus, wheel odometry, the four maps, a route
    away from the drive."""
    maps = "".join(
        f'[[localizer]]\nplugin = "visual-sparse-map"\nname = "{name}"\nframe = "map"\n'
        f'map = "{name}.map"\n\n'
        for name in SUBSETS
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
    mode: str, frames: list[StereoFrame], config: Path, seconds: float, fifo: int | None
) -> dict[str, object]:
    """One run of ``seconds``; the figures of the mode."""
    clock = MonotonicClock()
    cfg = load_robot_config(config, environ={})
    source = LoopSource([] if mode == "idle" else frames, clock)
    load_before = os.getloadavg()
    runtime = build_runtime(
        cfg,
        clock,
        localization="process" if mode == "process" else "thread",
        realtime_priority=fifo,
        source=source,
    )
    summary = runtime.run(duration_s=seconds, status_period_s=0.5)
    load_after = os.getloadavg()
    ticks = np.array(runtime.drive.driver.tick_stamps_ns, dtype=np.int64)
    jitter_ns = np.abs(np.diff(ticks) - runtime.period_ns).astype(np.float64)
    return {
        "mode": mode + ("" if fifo is None else f"+fifo{fifo}"),
        "switch_interval_s": sys.getswitchinterval(),
        "lateness_ms": lateness_stats(np.array(runtime.lateness_ns, dtype=np.float64)),
        "period_jitter_ms": lateness_stats(jitter_ns),
        "cycles": summary.cycles,
        "ended": summary.reason,
        "frames_per_s": summary.frames / seconds,
        "faults": summary.faults,
        "load_before": [round(x, 2) for x in load_before],
        "load_after": [round(x, 2) for x in load_after],
    }


def line(result: dict[str, object]) -> str:
    late = result["lateness_ms"]
    jit = result["period_jitter_ms"]
    assert isinstance(late, dict) and isinstance(jit, dict)
    return (
        f"{result['mode']:14s} lateness p50 {late['p50']:6.2f} p99 {late['p99']:6.2f} "
        f"max {late['max']:7.2f} ms | period jitter p50 {jit['p50']:6.2f} p99 {jit['p99']:6.2f} "
        f"max {jit['max']:7.2f} ms | loc {result['frames_per_s']:5.2f} frames/s (x4 maps) | "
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
    results = []
    for mode in args.modes.split(","):
        result = run_mode(mode, frames, config, args.seconds, args.fifo)
        print(line(result), flush=True)
        results.append(result)
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
