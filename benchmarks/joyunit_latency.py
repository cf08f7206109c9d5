"""Receive-to-odometry latency of the Joy Unit driver: from the simulator's send of a feedback
frame (the virtual bus stamps it with the wall clock) to the driver's odometry update in the
Notifier thread. Run: .venv/bin/python benchmarks/joyunit_latency.py [--seconds 5]"""

from __future__ import annotations

import argparse
import threading
import time

import numpy as np

from robotstack.cli.joyunit import build_driver
from robotstack.clock import MonotonicClock
from robotstack.drivers.joyunit import JoyUnitSimulator, WheelFeedback, load_profile, open_bus
from robotstack.drivers.joyunit.simulator import run_simulator
from robotstack.drivers.joyunit.virtual import unique_channel
from robotstack.estimate import PoseEstimate


class LatencyProbe:
    """Driver feedback callback: wall-clock now minus the frame's (wall-clock) send stamp, us."""

    def __init__(self, out: list[float]) -> None:
        self.out = out

    def __call__(self, sample: WheelFeedback, estimate: PoseEstimate) -> None:
        assert sample.original_stamp_ns is not None
        self.out.append((time.time_ns() - sample.original_stamp_ns) / 1e3)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=5.0)
    args = parser.parse_args()
    for name in ("joyunit-x", "joyunit-x-wheelspeed"):
        profile = load_profile(name)
        clock = MonotonicClock()
        channel = unique_channel()
        # Wall-clock stamps on send (no preserve_timestamps), as a kernel would stamp on receive.
        host, unit = (
            open_bus(interface="virtual", channel=channel, ignore_config=True) for _ in range(2)
        )
        sim = JoyUnitSimulator(bus=unit, profile=profile, start_ns=clock.now_ns())
        stop = threading.Event()
        sim_thread = threading.Thread(target=run_simulator, args=(sim, clock, stop), daemon=True)
        sim_thread.start()
        driver = build_driver(bus=host, profile=profile, clock=clock)
        latencies: list[float] = []
        driver.callbacks.append(LatencyProbe(latencies))
        driver.start()
        waiter = threading.Event()
        for _ in range(int(args.seconds * 10)):
            driver.set_velocity(0.5, 0.1)
            waiter.wait(0.1)
        driver.shutdown("benchmark over")
        stop.set()
        sim_thread.join()
        unit.shutdown()
        lat = np.array(latencies[5:])
        print(
            f"{name}: receive-to-odometry latency p50 {np.percentile(lat, 50):.0f} us, "
            f"p99 {np.percentile(lat, 99):.0f} us, max {lat.max():.0f} us over {len(lat)} frames"
        )


if __name__ == "__main__":
    main()
