"""Record a dataset: drive the simulated chair round a route over CAN and film it.

The chair and its driver are a :class:`~robotstack.runtime.sim_drive.RouteDrive` (the runtime's
simulated drive, commanded at the profile's command cycle by the waypoint follower on the
chair's true pose); at every frame period the stereo pair is rendered at the chair's true pose,
and every CAN frame the driver receives or sends goes into a candump log. Everything runs on
one manual clock starting at 0, so the recording is deterministic for a given seed and takes as
long as rendering takes, not as long as the drive.
"""

from __future__ import annotations

import contextlib
import copy
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import can

from robotstack.clock import NS_PER_S, ManualClock
from robotstack.drivers.joyunit import DEFAULT_PROFILE, SimNoise, load_profile
from robotstack.errors import InputError
from robotstack.geometry import Pose2D
from robotstack.runtime.sim_drive import open_route_drive
from robotstack.sim.camera import DEFAULT_CAMERA_HEIGHT_M, camera_mount
from robotstack.sim.dataset import DatasetWriter
from robotstack.sim.renderer import StereoRenderer
from robotstack.sim.world import load_world
from robotstack.tum import Trajectory

CAN_LOG = "can.log"
#: Channel name written in the candump log (the in-process virtual channel's name is unique per
#: process; the log must not depend on it, so that a recording is reproducible).
LOG_CHANNEL = "can0"
#: Stop a drive that has not finished after this many times its nominal duration (plus 30 s).
TIMEOUT_FACTOR = 2.0


@dataclass(frozen=True)
class RecordSettings:
    """What to record: world (name or path), condition (id or name), route, camera resolution,
    frame rate (Hz), driving speed (m/s), laps, seed (noise of camera and drive), the CAN profile,
    whether the drive has realistic imperfections (else ideal), an optional frame limit and the
    camera height (m)."""

    world: str = "office"
    condition: str = "1"
    route: str = "loop"
    resolution: str = "VGA"
    fps: float = 15.0
    speed_m_s: float = 0.5
    laps: float = 1.0
    seed: int = 0
    profile: str = DEFAULT_PROFILE
    drive_noise: bool = True
    max_frames: int | None = None
    camera_height_m: float = DEFAULT_CAMERA_HEIGHT_M


@dataclass(frozen=True)
class RecordSummary:
    """What a recording holds: frames, duration (s), distance driven (m, true), the odometry's
    end-point error (m) and the number of CAN frames logged."""

    path: Path
    frames: int
    duration_s: float
    distance_m: float
    odometry_end_error_m: float
    can_frames: int


def record(
    out: str | Path,
    settings: RecordSettings,
    *,
    progress: Callable[[int, int], None] | None = None,
) -> RecordSummary:
    """Drive and film ``settings`` into the dataset folder ``out``; ``progress(done, total)`` is
    called after every frame with the expected frame count."""
    if settings.fps <= 0 or settings.speed_m_s <= 0 or settings.laps <= 0:
        raise InputError("fps, speed and laps must be positive", field="settings")
    world = load_world(settings.world)
    condition = world.condition(settings.condition)
    route = world.route(settings.route)
    profile = load_profile(settings.profile)
    renderer = StereoRenderer(
        world,
        resolution=settings.resolution,
        mount=camera_mount(height_m=settings.camera_height_m),
        seed=settings.seed,
    )
    distance = route.length_m * settings.laps if route.closed else route.length_m
    nominal_s = distance / settings.speed_m_s
    expected = math.ceil(nominal_s * settings.fps) + 1
    if settings.max_frames is not None:
        expected = min(expected, settings.max_frames)
    start = route.pose_at(0.0)
    out = Path(out)
    writer = DatasetWriter(out, calibration=renderer.calibration)
    can_frames = 0
    stamps: list[int] = []
    poses: list[Pose2D] = []
    with contextlib.ExitStack() as closing:
        logger = can.Logger(str(out / CAN_LOG))
        closing.callback(logger.stop)

        def log(msg: can.Message, stamp_ns: int, _original_ns: int | None) -> None:
            nonlocal can_frames
            can_frames += 1
            logged = copy.copy(msg)  # the stack-clock stamp the driver used, a fixed channel
            logged.timestamp = stamp_ns / NS_PER_S
            logged.channel = LOG_CHANNEL
            logger.on_message_received(logged)

        chair = open_route_drive(
            route,
            profile=profile,
            clock=ManualClock(0),
            speed_m_s=settings.speed_m_s,
            distance_m=distance,
            noise=SimNoise.realistic() if settings.drive_noise else None,
            seed=settings.seed,
        )
        closing.callback(chair.close)  # before the log stops: its disable frames go in
        chair.drive.driver.add_frame_listener(log)
        frame_ns = round(NS_PER_S / settings.fps)
        deadline_ns = round((TIMEOUT_FACTOR * nominal_s + 30.0) * NS_PER_S)
        next_control, next_frame = 0, 0
        while True:
            now = min(next_control, next_frame)
            if now > deadline_ns:
                raise InputError(
                    f"the chair did not finish route {route.name!r} within "
                    f"{deadline_ns / NS_PER_S:.0f} s "
                    f"(progress {chair.follower.progress_m:.1f} m)",
                    field="route",
                )
            chair.sense(now)
            if now == next_frame:
                pose = chair.ground_truth
                frame = renderer.render(pose, condition, stamp_ns=now, sequence=len(stamps))
                writer.add_frame(frame)
                stamps.append(now)
                poses.append(pose)
                next_frame += frame_ns
                if progress is not None:
                    progress(len(stamps), expected)
                if settings.max_frames is not None and len(stamps) >= settings.max_frames:
                    break
                if chair.finished:
                    break
            if now == next_control:
                chair.act(now)
                next_control += chair.period_ns
    odometry = Trajectory.from_poses2d(chair.odometry_stamps_ns, chair.odometry_poses)
    true_end = chair.ground_truth.relative_to(start)
    odom_end = chair.odometry_poses[-1] if chair.odometry_poses else Pose2D.identity()
    writer.finish(
        metadata={
            "created_by": "robotstack sim record",
            "world": world.name,
            "world_seed": world.seed,
            "condition": {
                "id": condition.id,
                "name": condition.name,
                "time_of_day": condition.time_of_day,
                "blinds": condition.blinds,
            },
            "route": {"name": route.name, "length_m": route.length_m, "laps": settings.laps},
            "resolution": settings.resolution,
            "fps": settings.fps,
            "speed_m_s": settings.speed_m_s,
            "seed": settings.seed,
            "profile": profile.name,
            "drive_noise": "realistic" if settings.drive_noise else "none",
            "start_pose": {"x": start.x, "y": start.y, "yaw": start.yaw},
            "frames": {
                "groundtruth": "base_link in the world (map) frame",
                "odometry": "odom -> base_link, odom = the start pose",
            },
        },
        T_base_cam=renderer.T_base_cam,
        trajectories={
            "groundtruth": Trajectory.from_poses2d(stamps, poses),
            "odometry": odometry,
        },
        extra_files={"can_log": CAN_LOG},
    )
    return RecordSummary(
        path=out,
        frames=len(stamps),
        duration_s=(stamps[-1] if stamps else 0) / NS_PER_S,
        distance_m=chair.simulator.distance_m,
        odometry_end_error_m=true_end.distance_to(odom_end),
        can_frames=can_frames,
    )
