"""The IMU watchdog shared by the ZED2 stream and the runtime's IMU feeds."""

from __future__ import annotations

from robotstack.imu import SampleFreshness


def test_stale_until_a_sample_then_after_stale_s_without_one() -> None:
    fresh = SampleFreshness(stale_s=0.1)
    assert fresh.stale(0) and fresh.state(0) == "stale (no sample yet)"
    fresh.saw(1_000_000_000, 0)  # an empty poll is not a sample
    assert fresh.stale(1_000_000_000) and fresh.samples == 0
    fresh.saw(1_000_000_000, 4)
    assert not fresh.stale(1_100_000_000) and fresh.state(1_100_000_000) == "ok"
    assert fresh.stale(1_100_000_001) and fresh.state(1_350_000_000) == "stale (0.35 s)"
    fresh.saw(1_400_000_000, 2)
    assert fresh.samples == 6 and fresh.state(1_400_000_000) == "ok"
