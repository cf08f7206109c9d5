"""Builders of a run's components from a :class:`RobotConfig`: drive (bus, driver, optional
simulator peer), localization pipeline, map selector, reference line, follower and navigator,
and :func:`build_runtime`, the whole navigation runtime from them.

Each builder does one thing and takes what it needs, so the navigation runtime
(:mod:`robotstack.runtime.navigation`) and the simulated demo share one wiring. Nothing here
starts a thread or reads the wall clock; time comes from the injected ``clock``. The camera and
simulator modules are imported only by :func:`open_camera`, the runtime (and with it the
recorder's OpenCV and Foxglove) only by :func:`build_runtime`, so the drive builders stay cheap
to import (the Joy Unit CLI uses them).
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import can

from robotstack.clock import NS_PER_S, Clock
from robotstack.control.follower import WaypointFollower
from robotstack.control.reference_line import ReferenceLine, read_route
from robotstack.control.safety import SafetySupervisor
from robotstack.control.smoother import VelocitySmoother
from robotstack.drivers.joyunit.bus import open_bus
from robotstack.drivers.joyunit.driver import JoyUnitDriver, TickResult
from robotstack.drivers.joyunit.feedback import WheelFeedback
from robotstack.drivers.joyunit.profile import Profile, load_profile
from robotstack.drivers.joyunit.simulator import JoyUnitSimulator, SimNoise
from robotstack.drivers.joyunit.virtual import open_virtual_bus
from robotstack.errors import ConfigError, InputError
from robotstack.geometry import Pose2D
from robotstack.localizer_contract import LocalizerContext, LocalizerKind
from robotstack.localizers.visual.mapfile import load_map, spec_map_path
from robotstack.motion_limits import MotionLimits
from robotstack.plugins import PluginManager
from robotstack.runtime.navigator import Navigator
from robotstack.runtime.pipeline import LocalizationPipeline
from robotstack.selection.selector import MapSelector
from robotstack.stereo import StereoSource

if TYPE_CHECKING:  # the robot file's types only: the Joy Unit CLI imports this module lazily
    from robotstack.runtime.imu_feed import ImuFeed
    from robotstack.runtime.localization_loop import FrameLocalizer
    from robotstack.runtime.navigation import NavigationRuntime
    from robotstack.runtime.recorder import Recorder
    from robotstack.runtime.robot_config import RobotConfig


@dataclass
class Drive:
    """The drive of a run: the host ``driver`` with its ``supervisor`` (and smoother), the
    simulator peer on the same virtual channel (``None`` on a real bus), the ``profile`` and the
    effective ``limits`` (profile tightened by ``[limits]``)."""

    driver: JoyUnitDriver
    supervisor: SafetySupervisor
    simulator: JoyUnitSimulator | None
    profile: Profile = field(repr=False)
    limits: MotionLimits = field(repr=False)

    def sense(self, now_ns: int) -> list[WheelFeedback]:
        """The receive half of a control cycle at ``now_ns``: the simulator peer (when there is
        one) stepped up to ``now_ns``, every frame waiting on the bus handled by the driver
        (supervisor, odometry, frame listeners); returns the wheel feedback received since the
        last call (oldest first)."""
        if self.simulator is not None:
            self.simulator.step(now_ns)
        self.driver.poll()
        return self.driver.take_feedback()

    def actuate(self, now_ns: int, v_m_s: float, omega_rad_s: float) -> TickResult:
        """The send half at ``now_ns``: the setpoint (m/s, rad/s, base_link), then the driver's
        tick (supervisor, smoother, command frame)."""
        self.driver.set_velocity(v_m_s, omega_rad_s)
        return self.driver.tick(now_ns)

    def close(self) -> None:
        """Close the driver (disable frames, bus shutdown), then the simulator's bus."""
        self.driver.close()
        if self.simulator is not None:
            self.simulator.bus.shutdown()


def load_drive_profile(cfg: RobotConfig) -> Profile:
    """The ``can.profile`` drive profile (built-in name or resolved path)."""
    return load_profile(cfg.can.profile)


def build_supervisor(limits: MotionLimits, clock: Clock) -> SafetySupervisor:
    """A safety supervisor with the limits' command timeout and feedback watchdog, armed now."""
    return SafetySupervisor(
        command_timeout_s=limits.command_timeout_s,
        feedback_watchdog_s=limits.feedback_watchdog_s,
        start_ns=clock.now_ns(),
    )


def build_smoother(profile: Profile, limits: MotionLimits) -> VelocitySmoother:
    """A velocity smoother bounded by ``limits`` on the profile's track."""
    return VelocitySmoother(limits, track_m=profile.geometry.track_m)


def open_host_bus(cfg: RobotConfig) -> can.BusABC:
    """The host's bus from ``[can]``; ``virtual`` buses ignore python-can's user config files
    and never hear their own frames."""
    if cfg.can.interface == "virtual":
        return open_virtual_bus(cfg.can.channel, preserve_timestamps=False)
    return open_bus(interface=cfg.can.interface, channel=cfg.can.channel, bitrate=cfg.can.bitrate)


def open_simulator(
    profile: Profile,
    channel: str,
    clock: Clock,
    start_pose: Pose2D | None = None,
    *,
    noise: SimNoise | None = None,
    seed: int = 0,
) -> JoyUnitSimulator:
    """A Joy Unit simulator peer on its own ``virtual`` bus on ``channel``, its ground truth
    starting at ``start_pose`` (world frame), with drive imperfections ``noise`` (none by
    default) drawn from ``seed``; it stamps frames with its (the stack) clock, and is stepped by
    the runtime's control loop."""
    bus = open_virtual_bus(channel)
    return JoyUnitSimulator(
        bus=bus, profile=profile, clock=clock, initial_pose=start_pose, noise=noise, seed=seed
    )


def build_drive(
    cfg: RobotConfig,
    clock: Clock,
    *,
    sim_start: Pose2D | None = None,
    sim_noise: SimNoise | None = None,
    sim_seed: int = 0,
) -> Drive:
    """Profile, limits, bus, driver (supervisor + smoother, ``control.rate_hz``) and, when
    ``can.simulator`` is set, the simulator peer (opened first, so it hears the first command)
    with its ground truth at ``sim_start`` (e.g. :func:`start_pose`) and ``sim_noise``/``sim_seed``
    (see :func:`open_simulator`).

    Raises :class:`ConfigError` when the control period is longer than the limits' command
    timeout (every cycle would time out)."""
    profile = load_drive_profile(cfg)
    limits = cfg.limits_for(profile)
    if cfg.control.period_s >= limits.command_timeout_s:
        raise ConfigError(
            f"period {cfg.control.period_s:.3f} s is not below the command timeout "
            f"{limits.command_timeout_s:.3f} s",
            source=cfg.source_of("control.rate_hz"),
            field="control.rate_hz",
        )
    if cfg.can.simulator:  # the parser allows it on the virtual interface only
        return open_sim_drive(
            profile,
            clock,
            channel=cfg.can.channel,
            rate_hz=cfg.control.rate_hz,
            limits=limits,
            start_pose=sim_start,
            noise=sim_noise,
            seed=sim_seed,
        )
    supervisor = build_supervisor(limits, clock)
    driver = build_driver(
        bus=open_host_bus(cfg),
        profile=profile,
        clock=clock,
        limits=limits,
        supervisor=supervisor,
        rate_hz=cfg.control.rate_hz,
    )
    return Drive(driver, supervisor, None, profile, limits)


def open_sim_drive(
    profile: Profile,
    clock: Clock,
    *,
    channel: str,
    rate_hz: float,
    limits: MotionLimits | None = None,
    start_pose: Pose2D | None = None,
    noise: SimNoise | None = None,
    seed: int = 0,
    sender_stamps: bool = False,
) -> Drive:
    """The simulated chair: the Joy Unit simulator peer (:func:`open_simulator`, opened first
    so it hears the first command) and the host driver (:func:`build_driver`, ``limits``: the
    profile's own by default) on the ``virtual`` ``channel``. The host bus stamps a received
    frame with the wall clock on receipt, as SocketCAN's kernel does, or with
    ``sender_stamps`` keeps the simulator's stamp (its clock's time: deterministic on a manual
    clock)."""
    limits = limits if limits is not None else profile.limits
    simulator = open_simulator(profile, channel, clock, start_pose, noise=noise, seed=seed)
    supervisor = build_supervisor(limits, clock)
    try:
        driver = build_driver(
            bus=open_virtual_bus(channel, preserve_timestamps=sender_stamps),
            profile=profile,
            clock=clock,
            limits=limits,
            supervisor=supervisor,
            rate_hz=rate_hz,
        )
    except BaseException:
        simulator.bus.shutdown()
        raise
    return Drive(driver, supervisor, simulator, profile, limits)


def build_driver(
    *,
    bus: can.BusABC,
    profile: Profile,
    clock: Clock,
    limits: MotionLimits | None = None,
    supervisor: SafetySupervisor | None = None,
    rate_hz: float = 50.0,
) -> JoyUnitDriver:
    """A Joy Unit driver on ``bus`` wired to ``supervisor`` (default: :func:`build_supervisor`)
    and a ruckig smoother from ``limits`` (the profile's own by default), ticking at
    ``rate_hz``; the Joy Unit CLI drives with it exactly as the runtime does."""
    limits = limits if limits is not None else profile.limits
    return JoyUnitDriver(
        bus=bus,
        profile=profile,
        clock=clock,
        supervisor=supervisor if supervisor is not None else build_supervisor(limits, clock),
        smoother=build_smoother(profile, limits),
        rate_hz=rate_hz,
    )


def build_context(cfg: RobotConfig, clock: Clock) -> LocalizerContext:
    """The localizers' context: the clock, the front-end settings, the camera mount (only
    when ``[camera.mount]`` is given; otherwise each map uses its stored mount) and, with an
    ``[imu]``, the IMU's rotation into base_link (``imu_mount``:
    :meth:`RobotConfig.imu_to_base`)."""
    resources: dict[str, object] = {"visual_frontend": cfg.frontend}
    if cfg.camera.mount is not None:
        resources["camera_mount"] = cfg.camera.mount.T_base_cam()
    if cfg.imu.enabled:
        resources["imu_mount"] = cfg.imu_to_base()
    return LocalizerContext(clock=clock, resources=resources)


def localizer_kinds(cfg: RobotConfig, manager: PluginManager) -> dict[str, LocalizerKind]:
    """The kind of each ``[[localizer]]`` (by instance name) from its plugin's registration,
    without creating any localizer; an unknown plugin is the manager's clear error."""
    plugins = manager.localizer_plugins()
    kinds: dict[str, LocalizerKind] = {}
    for spec in cfg.localizers:
        if spec.plugin not in plugins:
            raise ConfigError(
                f"unknown localizer plugin {spec.plugin!r} (known: {', '.join(sorted(plugins))})",
                source=spec.source,
                field="plugin",
            )
        kinds[spec.name] = plugins[spec.plugin].kind
    return kinds


def build_pipeline(
    cfg: RobotConfig,
    clock: Clock,
    manager: PluginManager | None = None,
    *,
    kinds: Collection[LocalizerKind] | None = None,
) -> LocalizationPipeline:
    """Every ``[[localizer]]`` through the plugin manager (a default one when ``None``), or only
    those of ``kinds`` (e.g. the interoceptive ones, when the maps run in a worker process)."""
    manager = manager if manager is not None else PluginManager()
    specs = cfg.localizers
    if kinds is not None:
        of_kind = localizer_kinds(cfg, manager)
        specs = tuple(spec for spec in specs if of_kind[spec.name] in kinds)
    return LocalizationPipeline(manager=manager, specs=specs, context=build_context(cfg, clock))


def build_selector(
    cfg: RobotConfig, pipeline: LocalizationPipeline, *, map_names: Sequence[str] | None = None
) -> MapSelector:
    """The multi-map selector over the pipeline's map localizers (or ``map_names``, when the
    maps run elsewhere), with ``[selector]``."""
    maps = list(map_names) if map_names is not None else pipeline.names(LocalizerKind.MAP)
    if not maps:
        raise ConfigError(
            "no map localizer among [[localizer]]",
            source=cfg.source_of("localizer"),
            field="localizer",
        )
    return MapSelector(maps, cfg.selector)


def load_reference_line(cfg: RobotConfig) -> ReferenceLine:
    """The line to follow: ``route.file``, or the keyframe poses (x, y, yaw) of the map of the
    ``[[localizer]]`` named by ``route.map``."""
    route = cfg.route
    if route.file is not None:
        return read_route(route.file)
    spec = next(s for s in cfg.localizers if s.name == route.map)
    path = spec_map_path(spec)
    poses = load_map(path).reference_poses()
    try:
        return ReferenceLine.from_points(poses[:, :2], poses[:, 2], source=str(path))
    except InputError as exc:
        raise ConfigError(
            f"no usable reference line: {exc}", source=cfg.source_of("route.map"), field="route.map"
        ) from exc


def start_pose(cfg: RobotConfig, line: ReferenceLine) -> Pose2D:
    """The keyframe pose the route starts from (``route.start_index``, map frame)."""
    index = min(cfg.route.start_index, len(line) - 1)
    point = line.points_m[index]
    return Pose2D(float(point[0]), float(point[1]), float(line.yaws_rad[index]))


def open_camera(cfg: RobotConfig, clock: Clock, drive: Drive) -> StereoSource:
    """The ``camera.source``; a ``sim:`` source with the simulator peer on the bus becomes a
    :class:`ChairCamera` that renders where the simulated chair is (closed loop), from
    ``[camera.mount]`` when given (else the source's own mount)."""
    from robotstack.runtime.chair_camera import ChairCamera
    from robotstack.sim.renderer import StereoRenderer
    from robotstack.sim.source import SimSource
    from robotstack.sources import open_source

    source = open_source(cfg.camera.source, clock=clock)
    simulator = drive.simulator
    if simulator is None or not isinstance(source, SimSource):
        return source
    source.close()
    renderer = source.renderer
    if cfg.camera.mount is not None:  # the camera sits where the robot description says
        renderer = StereoRenderer(
            renderer.world,
            calibration=renderer.calibration,
            mount=cfg.camera.mount.T_base_cam(),
            seed=renderer.seed,
        )
    return ChairCamera(
        renderer=renderer,
        condition=source.condition,
        pose=lambda: simulator.ground_truth,
        clock=clock,
        fps=source.fps,
    )


def build_follower(cfg: RobotConfig, line: ReferenceLine) -> WaypointFollower:
    """The waypoint follower on ``line`` with ``[follower]``, started at ``route.start_index``
    (a :class:`ConfigError` naming the key when the index is off the line)."""
    start = cfg.route.start_index
    if start >= len(line):
        raise ConfigError(
            f"{start} is outside the reference line's keyframes 0..{len(line) - 1}",
            source=cfg.source_of("route.start_index"),
            field="route.start_index",
        )
    follower = WaypointFollower(line, cfg.follower)
    follower.reset(start)
    return follower


def build_navigator(
    cfg: RobotConfig,
    *,
    pipeline: LocalizationPipeline,
    selector: MapSelector,
    follower: WaypointFollower,
    limits: MotionLimits,
    map_names: Sequence[str] | None = None,
) -> Navigator:
    """The navigation core: pose age from ``control.max_pose_age_s``, odometry age from the
    drive's feedback watchdog; ``map_names`` when the maps run outside ``pipeline``."""
    return Navigator(
        pipeline=pipeline,
        selector=selector,
        follower=follower,
        max_pose_age_s=cfg.control.max_pose_age_s,
        max_odom_age_s=limits.feedback_watchdog_s,
        map_names=map_names,
    )


def open_imu(cfg: RobotConfig, clock: Clock, drive: Drive, *, sim_seed: int = 0) -> ImuFeed | None:
    """The ``[imu]`` feed: ``None`` when ``off``; ``sim``: the simulated IMU on the simulator
    peer's true pose (noise from ``sim_seed``); ``auto`` or a hidraw node: the ZED2 sensor
    interface. ``auto`` that finds none starts without it (the status shows it missing, and it
    is looked for again); a named node that cannot be opened is an error naming ``imu.device``."""
    from robotstack.drivers.zed2.hidraw import SensorError
    from robotstack.runtime.imu_feed import LiveImuFeed, sim_imu_feed

    imu = cfg.imu
    if not imu.enabled:
        return None
    if imu.device == "sim":
        simulator = drive.simulator
        if simulator is None:
            raise ConfigError(
                "the simulated IMU needs the simulator peer",
                source=cfg.source_of("imu.device"),
                field="imu.device",
            )
        return sim_imu_feed(
            clock,
            lambda: simulator.ground_truth,
            cfg.imu_to_base(),
            seed=sim_seed + IMU_SEED_OFFSET,
            stale_s=imu.stale_s,
        )
    feed = LiveImuFeed(clock, imu.device, stale_s=imu.stale_s)
    try:
        feed.start()
    except SensorError as exc:
        if imu.device != "auto":
            raise ConfigError(
                str(exc), source=cfg.source_of("imu.device"), field="imu.device"
            ) from exc
        feed.error = str(exc)
    return feed


#: Added to the drive's simulation seed for the simulated IMU's noise.
IMU_SEED_OFFSET = 7919


def control_period_ns(cfg: RobotConfig) -> int:
    """The control loop's period (ns)."""
    return round(NS_PER_S / cfg.control.rate_hz)


#: Where localization runs: in the camera thread, or in a worker process.
LOCALIZATION_MODES = ("thread", "process")


def build_runtime(
    cfg: RobotConfig,
    clock: Clock,
    *,
    recorder: Recorder | None = None,
    manager: PluginManager | None = None,
    localization: str = "thread",
    realtime_priority: int | None = None,
    source: StereoSource | None = None,
    sim_start: Pose2D | None = None,
    sim_noise: SimNoise | None = None,
    sim_seed: int = 0,
) -> NavigationRuntime:
    """Everything a run needs from a robot description: reference line, drive (the simulator
    peer starting at ``sim_start``, by default the route's start, with ``sim_noise`` and
    ``sim_seed``: :func:`build_drive`), pipeline, selector, follower, navigator, camera
    (``source`` instead of ``camera.source`` when given), IMU (:func:`open_imu`).
    ``localization``: ``thread`` (this process) or ``process`` (the map localizers in a worker
    process, frames through shared memory: :mod:`robotstack.runtime.worker`; this process keeps
    only the wheel odometry, so each map is loaded once). Whatever was opened is closed again when a
    later part fails."""
    from robotstack.runtime.navigation import NavigationRuntime
    from robotstack.runtime.robot_config import FILE_SOURCE_SCHEMES

    if localization not in LOCALIZATION_MODES:
        known = ", ".join(LOCALIZATION_MODES)
        raise ConfigError(f"unknown mode {localization!r} (known: {known})", field="localization")
    line = load_reference_line(cfg)
    drive = build_drive(
        cfg,
        clock,
        sim_start=sim_start if sim_start is not None else start_pose(cfg, line),
        sim_noise=sim_noise,
        sim_seed=sim_seed,
    )
    opened: list[Callable[[], None]] = [drive.close]
    try:
        localizer: FrameLocalizer | None = None
        map_names: list[str] | None = None
        kinds = None
        if localization == "process":
            from robotstack.runtime.worker import ProcessLocalizer

            # The maps are loaded in the worker only; this process keeps the wheel odometry.
            manager = manager if manager is not None else PluginManager()
            of_kind = localizer_kinds(cfg, manager)
            map_names = [name for name, kind in of_kind.items() if kind is LocalizerKind.MAP]
            kinds = {LocalizerKind.INTEROCEPTIVE}
            worker_priority = None if realtime_priority is None else max(1, realtime_priority - 3)
            localizer = ProcessLocalizer(cfg, names=map_names, realtime_priority=worker_priority)
            opened.append(localizer.close)
        pipeline = build_pipeline(cfg, clock, manager, kinds=kinds)
        navigator = build_navigator(
            cfg,
            pipeline=pipeline,
            selector=build_selector(cfg, pipeline, map_names=map_names),
            follower=build_follower(cfg, line),
            limits=drive.limits,
            map_names=map_names,
        )
        camera = source if source is not None else open_camera(cfg, clock, drive)
        opened.append(camera.close)
        imu = open_imu(cfg, clock, drive, sim_seed=sim_seed)
        if imu is not None:
            opened.append(imu.close)
        return NavigationRuntime(
            navigator=navigator,
            drive=drive,
            source=camera,
            clock=clock,
            period_ns=control_period_ns(cfg),
            recorder=recorder,
            localizer=localizer,
            realtime_priority=realtime_priority,
            replay=source is None and cfg.camera.spec.scheme in FILE_SOURCE_SCHEMES,
            imu=imu,
        )
    except BaseException:
        for close in reversed(opened):
            close()
        raise
