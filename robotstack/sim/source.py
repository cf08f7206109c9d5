"""The simulator as a :class:`StereoSource`: ``sim:WORLD?condition=2&route=loop``.

The camera drives along the route at a constant speed (exactly on the path, heading along it) and
renders one stereo pair per frame period. Parameters (all optional):

- ``condition``: id or name (default 1); ``route``: route name (default ``loop``);
- ``speed``: m/s along the route (0.5); ``fps``: frames per second (15); ``laps``: how many times
  round a closed route (1); ``start_m``: arc length where driving starts (0);
- ``resolution``: ``VGA`` (672x376, default) or ``HD720``; ``seed``: sensor-noise seed (0);
- ``height``: camera height above the floor (m, 1.0);
- ``timing``: ``sim`` (default) stamps frame ``k`` at ``t0 + k / fps`` with ``t0`` the clock's time
  at open and ends after the laps; ``clock`` renders wherever the chair is at the clock's current
  time (``speed * elapsed``) on every read, for a live loop, and never ends.

Ground truth: :attr:`SimSource.ground_truth` holds the base pose (world frame) of every frame
returned, :attr:`SimSource.T_base_cam` the camera mount.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from robotstack.clock import NS_PER_S, Clock
from robotstack.errors import InputError
from robotstack.geometry import Pose2D
from robotstack.sim.camera import DEFAULT_CAMERA_HEIGHT_M, camera_mount
from robotstack.sim.conditions import Condition
from robotstack.sim.renderer import StereoRenderer
from robotstack.sim.routes import Route
from robotstack.sim.world import World, load_world
from robotstack.stereo import StereoCalibration, StereoFrame
from robotstack.tum import Trajectory

if TYPE_CHECKING:
    from robotstack.sources import SourceSpec

DEFAULT_SPEED_M_S = 0.5
DEFAULT_FPS = 15.0


class SimSource:
    """Frames rendered along a route; see the module docstring. Keyword-only constructor:
    ``renderer``, ``condition``, ``route``, ``clock``, ``speed_m_s``, ``fps``, ``laps``,
    ``start_m``, ``timing`` (``"sim"`` or ``"clock"``)."""

    def __init__(
        self,
        *,
        renderer: StereoRenderer,
        condition: Condition,
        route: Route,
        clock: Clock,
        speed_m_s: float = DEFAULT_SPEED_M_S,
        fps: float = DEFAULT_FPS,
        laps: float = 1.0,
        start_m: float = 0.0,
        timing: str = "sim",
    ) -> None:
        if timing not in ("sim", "clock"):
            raise InputError(f"timing must be sim or clock, got {timing!r}", field="timing")
        self.renderer = renderer
        self.condition = condition
        self.route = route
        self.clock = clock
        self.speed_m_s = speed_m_s
        self.fps = fps
        self.timing = timing
        self.start_m = start_m
        self.distance_m = route.length_m * laps if route.closed else route.length_m - start_m
        self.frame_count = int(self.distance_m / speed_m_s * fps) + 1
        self._t0_ns = clock.now_ns()
        self._sequence = 0
        self._last_stamp_ns: int | None = None
        self._closed = False
        self.stamps_ns: list[int] = []
        self.poses: list[Pose2D] = []

    @property
    def calibration(self) -> StereoCalibration:
        """Rectified intrinsics of the rendered frames."""
        return self.renderer.calibration

    @property
    def T_base_cam(self) -> NDArray[np.float64]:
        """The camera mount (4x4, left eye optical frame -> base_link)."""
        return self.renderer.T_base_cam

    @property
    def world(self) -> World:
        """The simulated world."""
        return self.renderer.world

    def pose_at_time(self, elapsed_ns: int) -> Pose2D:
        """Ground-truth base pose (world frame) ``elapsed_ns`` after the start."""
        return self.route.pose_at(self.start_m + self.speed_m_s * elapsed_ns / NS_PER_S)

    def read(self) -> StereoFrame | None:
        """The next frame, or ``None`` after the last lap (``timing=sim``) or once closed."""
        if self._closed:
            return None
        if self.timing == "sim":
            if self._sequence >= self.frame_count:
                return None
            elapsed_ns = round(self._sequence * NS_PER_S / self.fps)
            stamp_ns = self._t0_ns + elapsed_ns
        else:
            stamp_ns = self.clock.now_ns()
            if self._last_stamp_ns is not None and stamp_ns <= self._last_stamp_ns:
                stamp_ns = self._last_stamp_ns + 1
            elapsed_ns = stamp_ns - self._t0_ns
        pose = self.pose_at_time(elapsed_ns)
        frame = self.renderer.render(
            pose, self.condition, stamp_ns=stamp_ns, sequence=self._sequence
        )
        self._sequence += 1
        self._last_stamp_ns = stamp_ns
        self.stamps_ns.append(stamp_ns)
        self.poses.append(pose)
        return frame

    @property
    def ground_truth(self) -> Trajectory:
        """Base poses (world frame) of the frames returned so far, stamped like them."""
        return Trajectory.from_poses2d(self.stamps_ns, self.poses)

    def close(self) -> None:
        """Stop delivering frames (safe to call twice)."""
        self._closed = True


def open_sim(spec: SourceSpec, *, clock: Clock) -> SimSource:
    """Open ``sim:WORLD?...`` (see the module docstring); ``WORLD`` defaults to ``office``."""
    spec.check_known(
        {
            "condition",
            "route",
            "speed",
            "fps",
            "laps",
            "start_m",
            "resolution",
            "seed",
            "height",
            "timing",
        }
    )
    try:
        world = load_world(spec.target or "office")
        condition = world.condition(spec.take("condition", "1") or "1")
        route = world.route(spec.take("route", "loop") or "loop")
        height = spec.get_float("height", DEFAULT_CAMERA_HEIGHT_M, positive=True)
        renderer = StereoRenderer(
            world,
            resolution=spec.take("resolution", "VGA") or "VGA",
            mount=camera_mount(height_m=height),
            seed=spec.get_int("seed", 0, min=0),
        )
        return SimSource(
            renderer=renderer,
            condition=condition,
            route=route,
            clock=clock,
            speed_m_s=spec.get_float("speed", DEFAULT_SPEED_M_S, positive=True),
            fps=spec.get_float("fps", DEFAULT_FPS, positive=True),
            laps=spec.get_float("laps", 1.0, positive=True),
            start_m=spec.get_float("start_m", 0.0, min=0.0),
            timing=spec.take("timing", "sim") or "sim",
        )
    except InputError as exc:
        if exc.source is None:
            raise spec.error(str(exc)) from exc
        raise
