"""Fixtures for the Joy Unit tests: a simulator and a thread-less driver on a virtual bus,
stepped together by a manual clock."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from robotstack.cli.joyunit import build_driver
from robotstack.clock import ManualClock
from robotstack.drivers.joyunit import JoyUnitDriver, JoyUnitSimulator, load_profile
from robotstack.drivers.joyunit.profile import Profile
from robotstack.drivers.joyunit.simulator import SimNoise
from robotstack.drivers.joyunit.virtual import virtual_bus_pair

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
