"""Control-loop period jitter at 50 Hz while four visual localizers run in the same program.

Run: ``.venv/bin/python benchmarks/bench_control_jitter.py [--seconds 15]``.

The control thread wakes every 20 ms (``Event.wait`` to the next deadline), runs the waypoint
follower and the ruckig smoother, and records how late it woke. Four visual localizers (maps of
conditions 1-4 of the simulated office, built from ground-truth poses, VGA) run on pre-rendered
frames at full rate:

- ``idle``: no localization (the machine's own scheduling noise);
- ``thread``: the front end and the four localizers in a thread of the same process (shared GIL);
- ``thread+switch``: the same with ``sys.setswitchinterval(0.0005)`` (default 0.005 s);
- ``process``: the same work in a separate process (its own GIL; frames would go through shared
  memory in the runtime, here the worker renders its own).

Figures depend on the machine's load: run ``uptime`` next to it.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from robotstack.clock import MonotonicClock
from robotstack.control.follower import WaypointFollower
from robotstack.control.reference_line import ReferenceLine
from robotstack.control.smoother import VelocitySmoother
from robotstack.drivers.joyunit.profile import load_profile
from robotstack.geometry import Pose2D
from robotstack.localizers.visual.frontend import FrontEnd, FrontEndConfig
from robotstack.localizers.visual.localizer import STEREO_FEATURES, VisualLocalizer
from robotstack.localizers.visual.model import VisualMap
from robotstack.localizers.visual.posed_map import map_from_posed_frames
from robotstack.sim.renderer import StereoRenderer
from robotstack.sim.world import load_world
from robotstack.stereo import StereoFrame

PERIOD_S = 0.02


def build_workload(n_frames: int) -> tuple[list[VisualMap], list[StereoFrame]]:
    """Four maps (conditions 1-4) of the first 12 m of the office's quick route, and frames."""
    world = load_world("office")
    route = world.route("quick")
    renderer = StereoRenderer(world, resolution="VGA")
    front_end = FrontEnd(FrontEndConfig())
    maps = []
    for condition_id in (1, 2, 3, 4):
        condition = world.condition(condition_id)
        features, poses = [], []
        for k, s in enumerate(np.arange(0.0, 12.0, 0.4)):
            pose = route.pose_at(float(s))
            frame = renderer.render(pose, condition, stamp_ns=k, sequence=k)
            features.append(front_end.extract(frame))
            poses.append(renderer.camera_pose(pose))
        maps.append(
            map_from_posed_frames(
                features, poses, T_base_cam=renderer.T_base_cam, condition=str(condition_id)
            )
        )
    condition = world.condition(1)
    frames = [
        renderer.render(route.pose_at(0.1 + 0.1 * k), condition, stamp_ns=0, sequence=k)
        for k in range(n_frames)
    ]
    return maps, frames


def localize_forever(
    maps: list[VisualMap], frames: list[StereoFrame], stop: Callable[[], bool]
) -> int:
    """Front end + every map on each frame, round and round until ``stop()``; frames done."""
    front_end = FrontEnd(FrontEndConfig())
    done = 0
    stamp_ns = 0
    while not stop():
        localizers = [VisualLocalizer(m, name=f"map{i}", frame="map") for i, m in enumerate(maps)]
        for frame in frames:
            if stop():
                break
            stamp_ns += 66_000_000
            features = front_end.extract(frame)
            for localizer in localizers:
                localizer.update(stamp_ns, {STEREO_FEATURES: features})
            done += 1
    return done


def _worker(n_frames: int, stop: Any, count: Any) -> None:
    """Process body: ``count`` (a shared int) is -1 while preparing, 0 while running, then the
    number of frames localized."""
    maps, frames = build_workload(n_frames)
    count.value = 0
    count.value = localize_forever(maps, frames, stop.is_set)


def control_loop(seconds: float) -> list[float]:
    """Run the 50 Hz loop for ``seconds``; returns each wake-up's lateness (s)."""
    clock = MonotonicClock()
    profile = load_profile("joyunit-x")
    limits = profile.limits
    smoother = VelocitySmoother(limits, track_m=profile.geometry.track_m)
    xs = np.linspace(0.0, 50.0, 200)
    follower = WaypointFollower(ReferenceLine.from_points(np.column_stack((xs, np.sin(xs)))))
    wake = threading.Event()
    lateness: list[float] = []
    start = clock.now_ns() / 1e9
    deadline = start + PERIOD_S
    pose = Pose2D(0.0, 0.1, 0.0)
    while deadline - start < seconds:
        now = clock.now_ns() / 1e9
        if deadline > now:
            wake.wait(deadline - now)
        lateness.append(clock.now_ns() / 1e9 - deadline)
        cmd = follower.command(pose)
        smoother.step(cmd.v_m_s, cmd.omega_rad_s, PERIOD_S)
        pose = Pose2D(pose.x + 0.01, pose.y, pose.yaw)
        deadline += PERIOD_S
    return lateness


def summary(label: str, lateness: list[float], frames: int, seconds: float) -> str:
    ms = np.array(lateness) * 1e3
    return (
        f"{label:14s} p50 {np.percentile(ms, 50):6.2f} ms  p99 {np.percentile(ms, 99):6.2f} ms  "
        f"max {ms.max():7.2f} ms  over 2 ms {np.mean(ms > 2.0) * 100:5.1f} %  "
        f"localization {frames / seconds:5.2f} frames/s (x4 maps)"
    )


def run_thread(maps: list[VisualMap], frames: list[StereoFrame], seconds: float) -> str:
    stop = threading.Event()
    result: list[int] = []
    worker = threading.Thread(
        target=lambda: result.append(localize_forever(maps, frames, stop.is_set)), daemon=True
    )
    worker.start()
    time.sleep(1.0)  # let it get going
    lateness = control_loop(seconds)
    stop.set()
    worker.join()
    return summary("thread", lateness, result[0], seconds + 1.0)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=15.0)
    parser.add_argument("--frames", type=int, default=30)
    args = parser.parse_args()
    seconds = args.seconds
    print(f"preparing 4 maps and {args.frames} VGA frames ...", flush=True)
    maps, frames = build_workload(args.frames)
    print(summary("idle", control_loop(seconds), 0, seconds), flush=True)
    print(run_thread(maps, frames, seconds), flush=True)
    default_interval = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)
    print(run_thread(maps, frames, seconds).replace("thread        ", "thread+switch "), flush=True)
    sys.setswitchinterval(default_interval)

    context = mp.get_context("spawn")
    stop = context.Event()
    count = context.Value("q", -1)
    process = context.Process(target=_worker, args=(args.frames, stop, count), daemon=True)
    process.start()
    while count.value < 0:
        time.sleep(0.1)
    time.sleep(1.0)
    lateness = control_loop(seconds)
    stop.set()
    process.join(timeout=60)
    print(summary("process", lateness, int(count.value), seconds + 1.0), flush=True)


if __name__ == "__main__":
    main()
