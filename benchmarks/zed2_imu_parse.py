"""CPU cost of parsing a 400 Hz ZED2 sensor stream, as a share of one core.

Generates ``--seconds`` of 400 Hz reports (64 bytes each, as hidraw returns them) and hands them
to ``ImuStream.poll`` in batches of 1, 4, 40 and 400 reports (what one poll finds waiting), which
parses them into ``SensorReports``, maps their stamps into the stack clock with ``StampMapper``
and builds core ``ImuSample``s. Prints thread CPU time per second of stream for each batch size.
Run: .venv/bin/python benchmarks/zed2_imu_parse.py [--seconds 60]"""

from __future__ import annotations

import argparse
import time

import numpy as np

from robotstack.clock import ManualClock
from robotstack.drivers.zed2.imu_stream import ImuStream
from robotstack.drivers.zed2.sensor_report import encode_reports

RATE_HZ = 400


def stream(seconds: float) -> list[bytes]:
    n = round(seconds * RATE_HZ)
    rng = np.random.default_rng(0)
    times = (np.arange(1, n + 1) * 1e9 / RATE_HZ).astype(np.int64)
    gyro = rng.normal(0.0, 0.3, (n, 3))
    accel = rng.normal(0.0, 0.5, (n, 3)) + np.array([0.0, 0.0, 9.81])
    return encode_reports(times, gyro, accel, frame_sync_count=np.arange(n) // 27, pad_to=64)


def cost(reports: list[bytes], batch: int) -> float:
    """Thread CPU seconds for ``ImuStream.poll`` to read, parse, stamp and convert ``reports``
    handed over ``batch`` at a time (the clock advances by the batch's duration per poll)."""
    clock = ManualClock(start_ns=10**12)
    chunks = iter(range(0, len(reports), batch))

    def read(max_reports: int) -> list[bytes]:
        i = next(chunks, len(reports))
        return reports[i : i + min(batch, max_reports)]

    stream = ImuStream(clock, read, new_env_scales=True)
    start = time.thread_time()
    for _ in range(0, len(reports), batch):
        clock.advance(batch * 2_500_000)
        stream.poll()
    elapsed = time.thread_time() - start
    assert stream.parser.counters.accepted == len(reports), stream.parser.counters
    return elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=60.0)
    args = parser.parse_args()
    reports = stream(args.seconds)
    for batch in (1, 4, 40, 400):
        cpu = min(cost(reports, batch) for _ in range(3))
        share = 100.0 * cpu / args.seconds
        print(
            f"batch {batch:4d}: {cpu * 1e3 / args.seconds:7.2f} ms CPU per stream second "
            f"= {share:.2f} % of one core ({1e6 * cpu / len(reports):.1f} us/report)"
        )


if __name__ == "__main__":
    main()
