"""The Joy Unit simulator as a HIL peer process whose ground truth can be asked for.

``python hil_sim_peer.py CHANNEL PROFILE`` imports, prints ``LOADED`` and waits for a stdin line
(so its start-up overlaps other work without its 50 Hz loading the machine), then runs
:class:`JoyUnitSimulator` on SocketCAN ``CHANNEL`` with :func:`run_simulator` in a thread (as
``robotstack joyunit sim`` does, stepping every 10 ms instead of 2 ms: one Python step takes
milliseconds in the VM), prints ``READY`` and takes one command per stdin line, answering on
stdout:

- ``GT`` → ``GT <x_m> <y_m> <yaw_rad> <commands> <command_timeouts> <sent> <step_errors>``
- ``SILENT 1|0`` → stop / resume publishing (``inject(silent=...)``), answers ``OK`` once two
  more steps have run (so no frame of an earlier step can follow the answer)
- ``QUIT`` → exit.

``robotstack joyunit sim`` prints its ground truth only when it ends; the HIL tests need it while
the simulator runs. A failing step (e.g. ``ENETDOWN`` while the link is down) is printed as
``STEP-ERROR <message>`` and stepping goes on, so one peer serves the link-fault test too.
"""

from __future__ import annotations

import sys
import threading

import can

from robotstack.clock import MonotonicClock
from robotstack.drivers.joyunit.profile import load_profile
from robotstack.drivers.joyunit.simulator import JoyUnitSimulator, run_simulator

#: Stepping period (s); frames stay due at the profile's cycle times.
STEP_S = 0.01


def main(channel: str, profile_name: str) -> None:
    """Run the simulator until ``QUIT`` or end of stdin."""
    print("LOADED", flush=True)
    sys.stdin.readline()
    profile = load_profile(profile_name)
    clock = MonotonicClock()
    stop = threading.Event()
    step_errors = 0
    with can.Bus(interface="socketcan", channel=channel) as bus:
        sim = JoyUnitSimulator(bus=bus, profile=profile, start_ns=clock.now_ns())
        steps = 0
        step = sim.step

        def counted_step(now_ns: int | None = None) -> None:
            nonlocal steps
            step(now_ns)
            steps += 1

        sim.step = counted_step  # type: ignore[method-assign]

        def run() -> None:
            nonlocal step_errors
            while not stop.is_set():
                try:
                    run_simulator(sim, clock, stop, period_s=STEP_S)
                except can.CanError as exc:
                    step_errors += 1
                    print(f"STEP-ERROR {exc}", flush=True)
                    stop.wait(0.01)

        thread = threading.Thread(target=run, name="sim", daemon=True)
        thread.start()
        print("READY", flush=True)
        for line in sys.stdin:
            words = line.split()
            if not words:
                continue
            if words[0] == "GT":
                gt, c = sim.ground_truth, sim.counters
                print(
                    f"GT {gt.x:.6f} {gt.y:.6f} {gt.yaw:.6f} {c.commands} {c.command_timeouts} "
                    f"{c.sent} {step_errors}",
                    flush=True,
                )
            elif words[0] == "SILENT":
                sim.inject(silent=words[1] == "1")
                target = steps + 2
                while steps < target and thread.is_alive():
                    stop.wait(0.001)
                print("OK", flush=True)
            elif words[0] == "QUIT":
                break
        stop.set()
        thread.join()


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
