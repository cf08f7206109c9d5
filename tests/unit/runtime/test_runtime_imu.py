"""The IMU in the runtime: ``[imu]`` in the robot file, the simulated IMU feeding the gyro-aided
odometry from the control loop (stamps mapped from the IMU's own clock), a stalled IMU shown as
stale with the odometry on wheel yaw, and the live feed that goes missing and comes back."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from navigation_scripted import PLUGIN_MODULES, WORLD, TickSource, write_config

from robotstack.clock import ManualClock
from robotstack.drivers.zed2.hidraw import SensorError
from robotstack.errors import ConfigError, InputError
from robotstack.geometry import Pose2D
from robotstack.imu import ImuSample
from robotstack.localizers.wheel_gyro_odometry import WheelGyroOdometryLocalizer
from robotstack.plugins import PluginManager
from robotstack.runtime import assembly
from robotstack.runtime.demo.session import demo_config
from robotstack.runtime.demo.settings import quick
from robotstack.runtime.imu_feed import LiveImuFeed, SimImuFeed
from robotstack.runtime.navigation import NavigationRuntime
from robotstack.runtime.recorder import McapRecorder
from robotstack.runtime.robot_config import RobotConfig, load_robot_config
from robotstack.sim.imu import ImuNoise, SimImu

PERIOD_NS = 20_000_000
GYRO = '[[localizer]]\nplugin = "wheel-gyro-odometry"\nname = "gyro-odo"\n'


def _config(directory: Path, imu: str, *, gyro: bool = True, simulator: bool = True) -> Path:
    path = write_config(directory, simulator=simulator, extra=imu)
    if gyro:
        text = path.read_text().replace(
            '[[localizer]]\nplugin = "wheel-odometry"\nname = "wheel-odometry"\n', GYRO
        )
        path.write_text(text)
    return path


def _load(directory: Path, imu: str, **kwargs: bool) -> RobotConfig:
    return load_robot_config(_config(directory, imu, **kwargs), environ={})


def _manager() -> PluginManager:
    modules = {**PLUGIN_MODULES, "wheel-gyro-odometry": "robotstack.localizers.wheel_gyro_odometry"}
    return PluginManager(autoload=False, builtins=modules)


def _runtime(cfg: RobotConfig, clock: ManualClock) -> NavigationRuntime:
    runtime = assembly.build_runtime(cfg, clock, manager=_manager(), source=TickSource(clock))
    # the scripted maps report this run's simulator pose, not one an earlier test left behind
    simulator = runtime.drive.simulator
    if simulator is not None:
        WORLD.reset(lambda: simulator.ground_truth)
    return runtime


def _gyro(runtime: NavigationRuntime) -> WheelGyroOdometryLocalizer:
    inner = runtime.navigator.pipeline.localizers["gyro-odo"].inner
    assert isinstance(inner, WheelGyroOdometryLocalizer)
    return inner


def _step(runtime: NavigationRuntime, clock: ManualClock, cycles: int) -> None:
    for i in range(cycles):
        clock.advance(PERIOD_NS)
        runtime.control.step(clock.now_ns())
        if i % 5 == 0:
            runtime.localization.step()


# -- the robot file ----------------------------------------------------------------------


def test_imu_keys_and_the_mount_into_base_link(tmp_path: Path) -> None:
    mount = "[camera.mount]\nx_m = 0.3\nyaw_rad = 0.5\n"
    path = _config(tmp_path, '[imu]\ndevice = "sim"\nroll_rad = 3.141592653589793\n')
    text = path.read_text().replace('source = "sim:office"\n', 'source = "sim:office"\n' + mount)
    path.write_text(text)
    cfg = load_robot_config(path, environ={})
    assert cfg.imu.device == "sim" and cfg.imu.stale_s == 0.1
    rotation = cfg.imu_to_base()
    # IMU upside down in the camera, the camera turned 0.5 rad left: IMU z is base -z
    np.testing.assert_allclose(rotation[2], [0.0, 0.0, -1.0], atol=1e-12)
    np.testing.assert_allclose(rotation @ [1.0, 0.0, 0.0], [math.cos(0.5), math.sin(0.5), 0], 1e-12)
    context = assembly.build_context(cfg, ManualClock())
    np.testing.assert_allclose(context.resources["imu_mount"], rotation)


def test_no_imu_table_is_off(tmp_path: Path) -> None:
    cfg = _load(tmp_path, "", gyro=False)
    assert not cfg.imu.enabled
    assert "imu_mount" not in assembly.build_context(cfg, ManualClock()).resources


@pytest.mark.parametrize(
    ("imu", "gyro", "simulator", "message"),
    [
        ("", True, True, r"imu\.device.*'gyro-odo' reads the IMU"),
        ('[imu]\ndevice = "usb"\n', False, True, r"imu\.device.*hidraw node path.*'usb'"),
        ('[imu]\ndevice = "sim"\n', False, False, r"imu\.device.*can\.simulator"),
        ('[imu]\ndevice = "auto"\nyaw_rad = 4.0\n', False, True, r"imu\.yaw_rad.*\[-pi, pi\]"),
        ('[imu]\ndevice = "auto"\nstale_s = 0\n', False, True, r"imu\.stale_s"),
        ('[imu]\ndevice = "auto"\nrate_hz = 400\n', False, True, r"rate_hz"),
    ],
)
def test_bad_imu_keys_are_named(
    tmp_path: Path, imu: str, gyro: bool, simulator: bool, message: str
) -> None:
    with pytest.raises(ConfigError, match=message):
        _load(tmp_path, imu, gyro=gyro, simulator=simulator)


# -- the simulated IMU in the control loop -----------------------------------------------


def test_sim_imu_drives_the_gyro_odometry_and_shows_ok(tmp_path: Path) -> None:
    clock = ManualClock(10**9)
    runtime = _runtime(_load(tmp_path, '[imu]\ndevice = "sim"\n'), clock)
    try:
        feed = runtime.imu
        assert isinstance(feed, SimImuFeed)
        _step(runtime, clock, 250)  # 5 s: the chair starts along the route
        counters = _gyro(runtime).odometry.counters
        assert counters.gyro_intervals > 100
        assert counters.wheel_yaw_intervals <= 2  # only before the first IMU samples
        assert runtime.status().imu == "ok"
        # stamps come from the IMU's clock (40 ppm fast, its own origin) through the mapper
        assert feed.mapper.resyncs == 0
        assert runtime.navigator.stats.states["following"] > 200
    finally:
        summary = runtime.close()
    assert summary.imu == "ok" and summary.faults == []


def test_a_stalled_sim_imu_is_stale_and_the_odometry_takes_wheel_yaw(tmp_path: Path) -> None:
    clock = ManualClock(10**9)
    runtime = _runtime(_load(tmp_path, '[imu]\ndevice = "sim"\n'), clock)
    try:
        feed = runtime.imu
        assert isinstance(feed, SimImuFeed)
        _step(runtime, clock, 150)
        counters = _gyro(runtime).odometry.counters
        before = counters.wheel_yaw_intervals
        feed.imu.step = lambda now_ns, pose: []  # type: ignore[method-assign]
        _step(runtime, clock, 50)
        assert runtime.status().imu.startswith("stale (")
        assert counters.wheel_yaw_intervals > before + 30
        estimate = runtime.navigator.last_odometry
        assert estimate is not None and estimate.ok  # plain wheel odometry, not a stop
    finally:
        runtime.close()


def test_sim_feed_stamps_keep_the_imu_spacing_on_the_stack_clock() -> None:
    imu = SimImu(start_ns=0, noise=ImuNoise(clock_ppm=1000.0), device_origin_ns=123 * 10**9)
    feed = SimImuFeed(imu, lambda: Pose2D(0.0, 0.0, 0.0))
    stamps: list[int] = []
    for now in range(0, 2 * 10**9 + 1, PERIOD_NS):
        batch = feed.poll(now)
        assert all(s.stamp_ns <= now for s in batch)
        stamps += [s.stamp_ns for s in batch]
    assert len(stamps) == 800 and stamps[-1] == 2 * 10**9
    spacing = np.diff(stamps)
    # within a batch the IMU clock's spacing (1000 ppm fast); the mapper takes the drift back
    # at each batch, so on average the stack clock's 2.5 ms
    assert np.count_nonzero(spacing == 2_502_500) == 700
    assert np.mean(spacing) == pytest.approx(2_500_000, rel=1e-4)


# -- the live feed -----------------------------------------------------------------------


@dataclass
class _Batch:
    samples: list[ImuSample]


@dataclass
class _Stream:
    clock: ManualClock
    fail: bool = False

    def poll(self) -> _Batch:
        if self.fail:
            raise SensorError("/dev/hidraw9: read failed (No such device)")
        return _Batch([ImuSample(self.clock.now_ns(), (0.0, 0.0, 0.1), (0.0, 0.0, 9.8))])


@dataclass
class _Live:
    stream: _Stream
    closed: list[bool] = field(default_factory=list)

    def close(self) -> None:
        self.closed.append(True)


def test_live_feed_goes_missing_and_comes_back() -> None:
    clock = ManualClock(10**9)
    opened: list[_Live] = []
    plugged = [False]

    def opener(_clock: object, device: str) -> _Live:
        if not plugged[0]:
            raise SensorError(f"no ZED sensor interface ({device})")
        opened.append(_Live(_Stream(clock)))
        return opened[-1]

    feed = LiveImuFeed(clock, "auto", retry_s=1.0, opener=opener)  # type: ignore[arg-type]
    with pytest.raises(SensorError):
        feed.start()
    assert feed.poll(clock.now_ns()) == []
    assert feed.state(clock.now_ns()) == "missing: no ZED sensor interface (auto)"
    plugged[0] = True
    clock.advance(PERIOD_NS)
    assert feed.poll(clock.now_ns()) == []  # not retried before retry_s
    clock.advance(10**9)
    assert len(feed.poll(clock.now_ns())) == 1 and feed.reopens == 1
    assert feed.state(clock.now_ns()) == "ok"
    clock.advance(150_000_000)
    assert feed.state(clock.now_ns()) == "stale (0.15 s)"
    opened[0].stream.fail = True  # unplugged mid-stream
    assert feed.poll(clock.now_ns()) == []
    assert opened[0].closed == [True]
    assert feed.state(clock.now_ns()) == "missing: /dev/hidraw9: read failed (No such device)"
    clock.advance(10**9)
    assert len(feed.poll(clock.now_ns())) == 1 and feed.reopens == 2
    feed.close()
    assert opened[1].closed == [True]


def test_a_named_hidraw_node_that_cannot_open_is_a_config_error(tmp_path: Path) -> None:
    cfg = _load(tmp_path, '[imu]\ndevice = "/nonexistent/hidraw7"\n', gyro=False)
    clock = ManualClock(10**9)
    drive = assembly.build_drive(cfg, clock)
    try:
        with pytest.raises(ConfigError, match=r"imu\.device.*hidraw7"):
            assembly.open_imu(cfg, clock, drive)
    finally:
        drive.close()


def test_auto_without_a_sensor_interface_starts_missing(tmp_path: Path) -> None:
    cfg = _load(tmp_path, '[imu]\ndevice = "auto"\n', gyro=False)
    clock = ManualClock(10**9)
    drive = assembly.build_drive(cfg, clock)
    try:
        feed = assembly.open_imu(cfg, clock, drive)
        assert isinstance(feed, LiveImuFeed)
        assert feed.state(clock.now_ns()).startswith("missing: ")
    finally:
        drive.close()


def test_a_recorded_run_has_the_imu_samples(tmp_path: Path) -> None:
    clock = ManualClock(10**9)
    cfg = _load(tmp_path, '[imu]\ndevice = "sim"\n')
    path = tmp_path / "run.mcap"
    recorder = McapRecorder(path, clock=clock, wall_clock=ManualClock(1_700_000_000 * 10**9))
    runtime = assembly.build_runtime(
        cfg, clock, manager=_manager(), source=TickSource(clock), recorder=recorder
    )
    try:
        _step(runtime, clock, 50)  # 1 s
    finally:
        runtime.close()
    with path.open("rb") as f:
        messages = list(make_reader(f).iter_messages(topics=["/imu"]))
    assert 390 <= len(messages) <= 400  # 400 Hz (none at the first cycle)
    body = json.loads(messages[-1][2].data)
    assert body["accel_z_m_s2"] == pytest.approx(9.81, abs=0.05)
    assert body["device_time_ns"] > body["stamp_ns"]  # the IMU clock's own origin


# -- the demo's choice of interoceptive source -------------------------------------------


def test_demo_odometry_choice_sets_the_localizer_and_the_sim_imu(tmp_path: Path) -> None:
    maps = {"map1": tmp_path / "m1.map", "map2": tmp_path / "m2.map"}
    for odometry, plugin, device in (
        ("wheel", "wheel-odometry", "off"),
        ("wheel-gyro", "wheel-gyro-odometry", "sim"),
    ):
        settings = quick().replace(odometry=odometry)
        cfg = demo_config(settings, 1, maps, reference_map="map1", channel="demo-test")
        assert cfg.localizers[0].plugin == plugin and cfg.localizers[0].name == plugin
        assert cfg.imu.device == device
    with pytest.raises(InputError, match=r"odometry.*wheel, wheel-gyro.*'gyro'"):
        quick().replace(odometry="gyro")
