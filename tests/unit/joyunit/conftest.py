"""Fixtures for the Joy Unit tests: a simulator and a thread-less driver on a virtual bus,
stepped together by a manual clock."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from robotstack.cli.joyunit import build_driver
from robotstack.clock import ManualClock, seconds_to_ns
from robotstack.drivers.joyunit import JoyUnitDriver, JoyUnitSimulator, load_profile
from robotstack.drivers.joyunit.profile import Profile
from robotstack.drivers.joyunit.simulator import SimNoise
from robotstack.drivers.joyunit.virtual import virtual_bus_pair
from robotstack.geometry import yaw_to_quaternion
from robotstack.tum import format_tum_line

PROFILES = ["joyunit-x", "joyunit-x-wheelspeed"]
START_NS = 1_000_000_000


class Rig:
    """Simulator + driver on one virtual channel; :meth:`run` steps both by the control period."""

    def __init__(self, profile: Profile, *, noise: SimNoise | None = None, **sim_kwargs: object):
        self.profile = profile
        self.clock = ManualClock(START_NS)
        self.host_bus, self.unit_bus = virtual_bus_pair()
        self.sim = JoyUnitSimulator(
            bus=self.unit_bus,
            profile=profile,
            start_ns=START_NS,
            noise=noise,
            **sim_kwargs,  # type: ignore[arg-type]
        )
        self.driver: JoyUnitDriver = build_driver(
            bus=self.host_bus, profile=profile, clock=self.clock
        )
        self.period_ns = self.driver.period_ns

    def cycle(self) -> None:
        """One control period: the simulator runs up to now, then the driver ticks."""
        now = self.clock.advance(self.period_ns)
        self.sim.step(now)
        self.driver.tick(now)

    def run(self, seconds: float, v: float | None = None, omega: float = 0.0) -> None:
        """Run ``seconds``, refreshing the setpoint (v, omega) every cycle when ``v`` is given."""
        for _ in range(round(seconds * 1e9 / self.period_ns)):
            if v is not None:
                self.driver.set_velocity(v, omega)
            self.cycle()

    def close(self) -> None:
        self.driver.close()
        self.unit_bus.shutdown()


@pytest.fixture(params=PROFILES)
def profile(request: pytest.FixtureRequest) -> Profile:
    return load_profile(request.param)


@pytest.fixture
def make_rig() -> type[Rig]:
    """The :class:`Rig` class, for tests that build several."""
    return Rig


@pytest.fixture
def rig(profile: Profile) -> Iterator[Rig]:
    r = Rig(profile)
    yield r
    r.close()


# -- a passenger car's CAN log (receive-only profile, docs/examples) ---------------------------

CAR_PROFILE = Path(__file__).parents[3] / "docs" / "examples" / "car-wheelspeeds.toml"
#: True rear wheel travel / what the car reports, and true effective track / the nominal one.
CAR_TRUE_SCALE = (1.009, 1.006, 1.025)


@dataclass(frozen=True)
class CarDrive:
    """A generated drive: the candump log, the ground truth (TUM, the log's clock, odom frame:
    identity at the first wheel-speed frame), a GNSS-like reference of the first 35 s in
    another frame, and the path length (m)."""

    log: Path
    truth: Path
    reference: Path
    distance_m: float
    mid_s: float


def _speed(t: np.ndarray) -> np.ndarray:
    return 19.0 * (1.0 - np.exp(-t / 4.0)) - 2.0 * np.sin(2 * np.pi * t / 37.0) ** 2


def _curvature(t: np.ndarray) -> np.ndarray:
    return 0.008 * np.sin(2 * np.pi * t / 23.0) + 0.004 * np.sin(2 * np.pi * t / 9.0 + 1.0)


def write_car_drive(folder: Path, *, seed: int = 7, duration_s: float = 60.0) -> CarDrive:
    """About 1 km in a minute: four wheel speeds (km/h, 0.01 resolution, noise, a speed-dependent
    tyre radius the calibration does not model) at ~83 Hz with stamp jitter on can0, a gateway
    copy of the same ID on can1, engine frames that overlap in the DBC, a 29-bit frame of the
    same ID number, and a few lines that are not candump frames."""
    profile = load_profile(CAR_PROFILE)
    rng = np.random.default_rng(seed)
    track_true = profile.geometry.track_width_m * CAR_TRUE_SCALE[2]
    t0 = 1_700_000_000.0
    dt = 0.001
    t = np.arange(0.0, duration_s, dt)
    v = _speed(t)
    kappa = _curvature(t)
    yaw = np.concatenate([[0.0], np.cumsum(v * kappa * dt)[:-1]])
    x = np.concatenate([[0.0], np.cumsum(v * np.cos(yaw) * dt)[:-1]])
    y = np.concatenate([[0.0], np.cumsum(v * np.sin(yaw) * dt)[:-1]])
    sample_t = np.arange(0.0, duration_s - 0.05, 0.012)
    sample_t[1:] += rng.uniform(-5e-4, 5e-4, len(sample_t) - 1)
    lines: list[tuple[float, str]] = []
    wheel_id = profile.feedback.message.frame_id
    for ts in sample_t:
        vi = float(np.interp(ts, t, v))
        ki = float(np.interp(ts, t, kappa))
        true_l, true_r = vi * (1 - ki * track_true / 2), vi * (1 + ki * track_true / 2)
        tyre = 1.0 + 3e-4 * vi
        rep_l = true_l / (CAR_TRUE_SCALE[0] * tyre) * 3.6 + rng.normal(0, 0.03)
        rep_r = true_r / (CAR_TRUE_SCALE[1] * tyre) * 3.6 + rng.normal(0, 0.03)
        values = {
            "WheelSpeedFL": max(0.0, vi * 3.6 * (1 - ki * 0.7)),
            "WheelSpeedFR": max(0.0, vi * 3.6 * (1 + ki * 0.7)),
            "WheelSpeedRL": max(0.0, rep_l),
            "WheelSpeedRR": max(0.0, rep_r),
        }
        data = profile.feedback.message.encode(values, scaling=True, strict=False)
        stamp = t0 + float(ts)
        lines.append((stamp, f"can0 {wheel_id:03X}#{data.hex().upper()}"))
        lines.append((stamp + 2e-4, f"can1 {wheel_id:03X}#{data.hex().upper()}"))
    for ts in np.arange(0.0, duration_s, 0.01):
        lines.append((t0 + ts + 3e-4, f"can0 200#{rng.bytes(8).hex().upper()}"))
        lines.append((t0 + ts + 6e-4, f"can1 {0x300 + int(ts * 100) % 40:03X}#0102"))
    for ts in np.arange(0.0, duration_s, 0.5):
        lines.append((t0 + ts + 9e-4, f"can0 {wheel_id:08X}#0011223344556677"))
    lines.sort()
    log = folder / "car.log"
    with log.open("w") as out:
        for index, (stamp, text) in enumerate(lines):
            if index in (10, 5000):
                out.write("this line is not a frame\n")
            out.write(f"({stamp:.6f}) {text}\n")
    truth_rows = []
    for ts in sample_t:
        truth_rows.append(
            format_tum_line(
                seconds_to_ns(t0 + ts),
                (
                    float(np.interp(ts, t, x)),
                    float(np.interp(ts, t, y)),
                    0.0,
                    *yaw_to_quaternion(float(np.interp(ts, t, yaw))),
                ),
            )
        )
    truth = folder / "truth.tum"
    truth.write_text("\n".join(truth_rows) + "\n")
    angle = 0.7
    rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    reference_rows = []
    for ts in np.arange(0.05, 35.0, 0.1):
        point = rotation @ np.array([np.interp(ts, t, x), np.interp(ts, t, y)])
        point += np.array([1000.0, -2000.0]) + rng.normal(0, 0.03, 2)
        reference_rows.append(
            format_tum_line(seconds_to_ns(t0 + ts), (*point, 30.0, 0.0, 0.0, 0.0, 1.0))
        )
    reference = folder / "gnss.tum"
    reference.write_text("\n".join(reference_rows) + "\n")
    distance = float(np.sum(v) * dt)
    return CarDrive(log, truth, reference, distance, t0 + duration_s / 2)


@pytest.fixture(scope="session")
def car_drive(tmp_path_factory: pytest.TempPathFactory) -> CarDrive:
    return write_car_drive(tmp_path_factory.mktemp("car"))
