"""CPU cost of parsing a 400 Hz ZED2 sensor stream, as a share of one core.

Generates ``--seconds`` of 400 Hz reports (64 bytes each, as hidraw returns them), then parses
them in batches of ``--batch`` reports (the number a reader collects per poll) into
``SensorReports``, maps their stamps into the stack clock with ``StampMapper`` and builds core
``ImuSample``s. Prints thread CPU time per second of stream for each batch size.
Run: .venv/bin/python benchmarks/zed2_imu_parse.py [--seconds 60]"""

from __future__ import annotations

import argparse
import time

import numpy as np

from robotstack.clock import StampMapper
from robotstack.drivers.zed2.sensor_report import ReportParser, encode_reports

RATE_HZ = 400


def stream(seconds: float) -> list[bytes]:
    n = round(seconds * RATE_HZ)
    rng = np.random.default_rng(0)
    times = (np.arange(1, n + 1) * 1e9 / RATE_HZ).astype(np.int64)
    gyro = rng.normal(0.0, 0.3, (n, 3))
    accel = rng.normal(0.0, 0.5, (n, 3)) + np.array([0.0, 0.0, 9.81])
    return encode_reports(times, gyro, accel, frame_sync_count=np.arange(n) // 27, pad_to=64)


def cost(reports: list[bytes], batch: int) -> float:
    """Thread CPU seconds to parse, stamp and convert ``reports`` in batches of ``batch``."""
    parser = ReportParser(new_env_scales=True)
    mapper = StampMapper()
    received = 10**12
    start = time.thread_time()
    for i in range(0, len(reports), batch):
        parsed = parser.parse(reports[i : i + batch])
        received += batch * 2_500_000
        stamps = [mapper.map(t, received) for t in parsed.device_time_ns.tolist()]
        parsed.imu_samples(stamps)
    elapsed = time.thread_time() - start
    assert parser.counters.accepted == len(reports), parser.counters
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
