"""Control-loop period jitter of the Joy Unit driver thread at 50 and 100 Hz, idle and with both
cores loaded by busy processes. Driver and simulator run on a virtual bus in real time.

Run: .venv/bin/python benchmarks/joyunit_jitter.py [--seconds 5] [--fifo]

``--fifo`` runs the driver and simulator threads with SCHED_FIFO priority 10 (needs root or
CAP_SYS_NICE); the load processes always stay SCHED_OTHER, so they cannot starve the machine.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import threading

import numpy as np

from robotstack.cli.joyunit import build_driver
from robotstack.clock import MonotonicClock
from robotstack.drivers.joyunit import JoyUnitSimulator, load_profile
from robotstack.drivers.joyunit.simulator import run_simulator
from robotstack.drivers.joyunit.virtual import virtual_bus_pair


def burn(stop: multiprocessing.synchronize.Event) -> None:
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    x = 0
    while not stop.is_set():
        for _ in range(100_000):
            x += 1


def measure(rate_hz: float, seconds: float) -> np.ndarray:
    profile = load_profile("joyunit-x")
    clock = MonotonicClock()
    host, unit = virtual_bus_pair()
    sim = JoyUnitSimulator(bus=unit, profile=profile, start_ns=clock.now_ns())
    stop = threading.Event()
    sim_thread = threading.Thread(target=run_simulator, args=(sim, clock, stop), daemon=True)
    sim_thread.start()
    driver = build_driver(bus=host, profile=profile, clock=clock, rate_hz=rate_hz)
    driver.start()
    waiter = threading.Event()
    for _ in range(int(seconds * 10)):
        driver.set_velocity(0.5, 0.1)
        waiter.wait(0.1)
    stamps = np.array(driver.tick_stamps_ns, dtype=np.int64)
    driver.shutdown("benchmark over")
    stop.set()
    sim_thread.join()
    unit.shutdown()
    return np.diff(stamps[5:]) / 1e6  # ms


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--fifo", action="store_true", help="SCHED_FIFO 10 for the driver")
    args = parser.parse_args()
    policy = "SCHED_FIFO 10" if args.fifo else "SCHED_OTHER"
    for loaded in (False, True):
        stop = multiprocessing.Event()
        burners = [
            multiprocessing.Process(target=burn, args=(stop,), daemon=True)
            for _ in range(2 if loaded else 0)
        ]
        for p in burners:
            p.start()
        if args.fifo:  # after the load processes exist: they keep SCHED_OTHER
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        try:
            for rate in (50.0, 100.0):
                periods = measure(rate, args.seconds)
                nominal = 1000.0 / rate
                error = np.abs(periods - nominal)
                print(
                    f"{policy} {rate:.0f} Hz {'loaded (2 busy)' if loaded else 'idle':>15}: "
                    f"period p50 {np.percentile(periods, 50):.3f} ms; |period - {nominal:.0f} ms| "
                    f"p50 {np.percentile(error, 50):.3f} p99 {np.percentile(error, 99):.3f} "
                    f"max {error.max():.3f} ms over {len(periods)} cycles"
                )
        finally:
            if args.fifo:
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            stop.set()
            for p in burners:
                p.join()


if __name__ == "__main__":
    main()
