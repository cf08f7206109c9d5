"""Frames decoded per second by the Joy Unit codec (cantools), per profile, against the rate
the profile needs. Run: .venv/bin/python benchmarks/joyunit_decode.py"""

from __future__ import annotations

import time

from robotstack.drivers.joyunit import ProfileCodec, load_profile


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


def main() -> None:
    for name in ("joyunit-x", "joyunit-x-wheelspeed"):
        bench(name)


if __name__ == "__main__":
    main()
