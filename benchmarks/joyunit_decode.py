"""Frames decoded per second by the Joy Unit codec (cantools), per profile, against the rate
the profile needs; then a whole candump log of a car (``docs/examples/car-wheelspeeds.toml``)
read, decoded and integrated as ``robotstack odometry`` does, with the peak memory.
Run: .venv/bin/python benchmarks/joyunit_decode.py [--log-frames N]"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

from robotstack.drivers.joyunit import ProfileCodec, load_profile
from robotstack.drivers.joyunit.logs import LogStats, odometry_samples

CAR_PROFILE = Path(__file__).parents[1] / "docs" / "examples" / "car-wheelspeeds.toml"


def rate(fn: object, frames: list[object], seconds: float = 1.0) -> float:
    n = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        for msg in frames:
            fn(msg)  # type: ignore[operator]
        n += len(frames)
    return n / (time.perf_counter() - start)


def bench(name: str) -> None:
    profile = load_profile(name)
    codec = ProfileCodec(profile)
    if profile.feedback.count_modulus is not None:
        feedback = codec.encode_feedback_counts(1234, 4321)
    else:
        feedback = codec.encode_feedback_speeds(2.0, 2.1)
    status = codec.encode_status(state=profile.status.host_control_state, battery_voltage_v=24.0)
    needed = 1 / profile.feedback.cycle_time_s + 1 / profile.status.cycle_time_s
    if profile.battery is not None and profile.battery.cycle_time_s is not None:
        needed += 1 / profile.battery.cycle_time_s
    full = rate(lambda m: codec.decode(m, 0, None), [feedback, status])
    message = profile.feedback.message
    raw = rate(lambda m: message.decode(m.data), [feedback])
    encode = rate(lambda _: codec.encode_command(0.5, 0.1, enable=True, counter=3), [None])
    print(
        f"{name}: codec.decode {full:,.0f} frames/s (checked, typed); "
        f"cantools Message.decode {raw:,.0f} frames/s; encode_command {encode:,.0f}/s; "
        f"profile needs {needed:.0f} frames/s -> headroom x{full / needed:,.0f}"
    )


def write_car_log(path: Path, frames: int) -> None:
    """``frames`` candump lines: wheel speeds at 83 Hz on can0 between engine frames on can0
    and other IDs on can1 (about a third of them wheel speeds)."""
    profile = load_profile(CAR_PROFILE)
    message = profile.feedback.message
    with path.open("w") as out:
        for i in range(frames):
            stamp = 1_700_000_000.0 + i * 0.004
            if i % 3 == 0:
                kmh = 50.0 + (i % 1000) * 0.01
                names = [s.name for s in message.signals]
                data = message.encode(dict.fromkeys(names, kmh), scaling=True).hex()
                out.write(f"({stamp:.6f}) can0 1A0#{data}\n")
            elif i % 3 == 1:
                out.write(f"({stamp:.6f}) can0 200#0011223344556677\n")
            else:
                out.write(f"({stamp:.6f}) can1 {0x300 + i % 40:03X}#0102\n")


def bench_log(frames: int) -> None:
    profile = load_profile(CAR_PROFILE)
    with tempfile.TemporaryDirectory() as folder:
        log = Path(folder) / "car.log"
        write_car_log(log, frames)
        size_mb = log.stat().st_size / 1e6
        before_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        stats = LogStats()
        start = time.perf_counter()
        for _ in odometry_samples(log, profile, channel="can0", stats=stats):
            pass
        elapsed = time.perf_counter() - start
        after_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(
        f"car log {size_mb:.0f} MB, {stats.frames:,} frames ({stats.used:,} wheel speeds): "
        f"{stats.frames / elapsed:,.0f} frames/s read, {stats.used / elapsed:,.0f} feedback "
        f"frames/s decoded and integrated; peak RSS {before_kb / 1024:.0f} MB before, "
        f"{after_kb / 1024:.0f} MB after"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--log-frames", type=int, default=1_000_000)
    args = parser.parse_args()
    for name in ("joyunit-x", "joyunit-x-wheelspeed"):
        bench(name)
    bench_log(args.log_frames)


if __name__ == "__main__":
    main()
