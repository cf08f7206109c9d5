"""Settings of the demo run: plain data only (they cross into spawned worker processes).

Two presets: :func:`quick` (a ~14 m open route from the aisle onto the window side, the region
where the conditions differ) and :func:`full` (the world's 49 m ``loop`` around the island).

The selector window: paper 000 used w = 100 steps at its own frame rate (ORB-SLAM2 at 10-15 Hz,
so 7-10 s of history). Here a localization step is a camera frame at ``camera_hz`` (3 Hz, chosen
for the compute budget: render + front end + four localizers cost about 0.6-0.9 s per frame on
a busy 2-core machine), so w = 15 keeps 5 s of history: long enough that the mean of eq. (1)
smooths the per-frame jitter of a visual pose, short enough that the chair starts after a 5 s
warm-up and that a map that went wrong is detected within a few metres.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from robotstack.config import ConfigView
from robotstack.errors import InputError
from robotstack.ranges import NON_NEGATIVE, POSITIVE, check_fields
from robotstack.selection.params import SelectorParams
from robotstack.sim.routes import Route
from robotstack.sim.world import World

#: The changed region of the office world: north of the central island (y >= 7.5 m), the window
#: side, where daylight, sun and blinds differ between the conditions (docs/demo.md).
CHANGED_REGION_MIN_Y_M = 7.5

#: Map builders (see :mod:`robotstack.runtime.demo.maps`).
MAPPERS = ("slam", "posed")
#: Interoceptive sources of the selector (``--odometry``) -> (localizer plugin, instance name).
ODOMETRY_SOURCES: dict[str, tuple[str, str]] = {
    "wheel": ("wheel-odometry", "wheel-odometry"),
    "wheel-gyro": ("wheel-gyro-odometry", "wheel-gyro-odometry"),
}

#: Corner points (world frame, m) of the quick route: north up the aisle between the island's
#: blocks, then west along the windows.
QUICK_POINTS: tuple[tuple[float, float], ...] = ((11.5, 3.5), (11.5, 9.5), (3.0, 9.5))


#: The range of each numeric setting the selector and the follower do not check themselves.
_RANGES = {
    "map_spacing_m": POSITIVE,
    "camera_hz": POSITIVE,
    "control_hz": POSITIVE,
    "speed_m_s": POSITIVE,
    "timeout_factor": POSITIVE,
    "start_m": NON_NEGATIVE,
}


@dataclass(frozen=True)
class DemoSettings:
    """Everything a demo run depends on (SI units).

    - ``world``: sim world name; ``conditions``: condition ids (maps 1-4 are built under them);
    - ``route_name``: a route of the world, or ``"quick"`` for :data:`QUICK_POINTS` (open);
      ``route_points`` / ``route_closed`` / ``corner_radius_m`` are filled by :meth:`route`;
    - ``resolution``: camera resolution (``VGA`` or ``HD720``); camera mount
      ``mount_forward_m``/``mount_left_m``/``mount_height_m`` (as in ``configs/sim.toml``);
    - ``mapper``: ``slam`` (default: the stereo mapper on the mapping drives with their wheel
      odometry, then alignment to map 1, as a user builds maps) or ``posed`` (maps at the
      simulator's true poses, a reference), see :mod:`robotstack.runtime.demo.maps`;
    - ``map_spacing_m``: distance between the frames of a map-construction drive;
      ``map_seed``: sensor-noise seed of those drives (the evaluation drives use
      ``run_seed``, so maps and runs see different noise, as in the paper's two recordings);
    - ``camera_hz``: localization steps per second; ``control_hz``: the control cycle;
    - selector: ``window`` (w), ``alpha``, ``e_th_m``; ``selector_on_empty`` (``reinit``,
      ``restart`` or ``hold``: when every compared valid map goes missing),
      ``removal_factor``/``removal_margin`` (Algorithm 1 removes a map only when its v exceeds
      the other's by this factor and this margin; 1 and 0 are the paper's rule; see
      docs/selection.md); ``max_pose_age_s``: the navigator's limit on the age of the last
      valid selection;
    - ``inject_gaps``: seeded LOST stretches and late frames in the map localizers' output,
      between the localizers and the selector (:mod:`robotstack.runtime.demo.gaps`); it
      changes the drives, not the maps, so it is not part of the map cache key;
    - follower: ``speed_m_s`` (V_m), ``lookahead_m``, ``alpha_s``, ``heading_threshold_rad``,
      ``max_yaw_rate_rad_s``, ``goal_tolerance_m``;
    - ``odometry_noise``: realistic wheel slip and encoder noise in the Joy Unit simulator;
    - ``odometry``: the interoceptive source of the selector's eqs. 1-4 and of the navigator,
      ``wheel`` (wheel odometry) or ``wheel-gyro`` (wheel translation, heading from the
      simulated IMU's gyroscope: ``wheel-gyro-odometry``); it changes the drives, not the maps;
    - ``timeout_factor``: a run that has not reached the goal after this many times the nominal
      driving time (plus the warm-up) is stopped and reported as not completed;
    - ``start_m``/``limit_m``: when ``limit_m`` is set, the route is cut to the ``limit_m``
      metres that begin ``start_m`` along it (tests);
    - ``drives``: the running conditions driven (default: every condition of ``conditions``).
    """

    world: str = "office"
    conditions: tuple[int, ...] = (1, 2, 3, 4)
    route_name: str = "quick"
    resolution: str = "VGA"
    mount_forward_m: float = 0.35
    mount_left_m: float = 0.06
    mount_height_m: float = 1.05
    mapper: str = "slam"
    map_spacing_m: float = 0.3
    map_seed: int = 1000
    run_seed: int = 2000
    camera_hz: float = 3.0
    control_hz: float = 50.0
    window: int = 15
    alpha: float = 0.2
    e_th_m: float = 0.2
    selector_on_empty: str = "reinit"
    removal_factor: float = 1.0
    removal_margin: float = 0.0
    inject_gaps: bool = False
    max_pose_age_s: float = 1.0
    speed_m_s: float = 0.5
    lookahead_m: float = 1.0
    alpha_s: float = 1.0
    heading_threshold_rad: float = 0.35
    max_yaw_rate_rad_s: float = 0.6
    goal_tolerance_m: float = 0.2
    odometry_noise: bool = True
    odometry: str = "wheel"
    timeout_factor: float = 2.5
    start_m: float = 0.0
    limit_m: float | None = None
    drives: tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        if not self.conditions:
            raise InputError("at least one condition is needed", field="conditions")
        if len(set(self.conditions)) != len(self.conditions):
            raise InputError(f"conditions repeat: {self.conditions}", field="conditions")
        check_fields(self, _RANGES, error=InputError)
        if self.mapper not in MAPPERS:
            raise InputError(
                f"must be one of {', '.join(MAPPERS)}, got {self.mapper!r}", field="mapper"
            )
        if self.odometry not in ODOMETRY_SOURCES:
            raise InputError(
                f"must be one of {', '.join(ODOMETRY_SOURCES)}, got {self.odometry!r}",
                field="odometry",
            )
        if self.camera_hz > self.control_hz:
            raise InputError("the camera rate cannot exceed the control rate", field="camera_hz")
        if self.limit_m is not None and not self.limit_m > 1.0:
            raise InputError(f"must be more than 1 m, got {self.limit_m!r}", field="limit_m")
        self.selector_params()  # the selector's own checks, naming the key
        unknown = sorted(set(self.drives or ()) - set(self.conditions))
        if unknown:
            raise InputError(
                f"condition {unknown[0]} is driven but has no map (maps: {self.conditions})",
                field="drives",
            )

    @property
    def driven(self) -> tuple[int, ...]:
        """The running conditions driven."""
        return self.drives if self.drives is not None else self.conditions

    @property
    def frame_every(self) -> int:
        """Control cycles per camera frame."""
        return max(1, round(self.control_hz / self.camera_hz))

    @property
    def frame_period_s(self) -> float:
        """Time between two localization steps (s): ``frame_every`` control cycles."""
        return self.frame_every / self.control_hz

    @property
    def selector_max_age_s(self) -> float:
        """The selector's ``max_age_s``: one and a half frame periods (at least 0.2 s), so a
        map estimate one frame late is still used and one two frames late is stale."""
        return max(0.2, 1.5 / self.camera_hz)

    def selector_table(self) -> dict[str, object]:
        """The ``[selector]`` table of the drives' robot description."""
        return {
            "window": self.window,
            "alpha": self.alpha,
            "e_th_m": self.e_th_m,
            "max_age_s": self.selector_max_age_s,
            "on_empty": self.selector_on_empty,
            "removal_factor": self.removal_factor,
            "removal_margin": self.removal_margin,
        }

    def selector_params(self) -> SelectorParams:
        """The selector parameters of the drives, checked by the selector's own parser."""
        return SelectorParams.from_config(ConfigView(self.selector_table(), source="demo settings"))

    def route(self, world: World) -> Route:
        """The route driven (and mapped), world frame; cut to ``limit_m`` when set."""
        if self.route_name == "quick":
            base = Route("quick-demo", list(QUICK_POINTS), closed=False, corner_radius_m=1.5)
        else:
            base = world.route(self.route_name)
        if self.limit_m is None:
            return base
        return cut_route(base, self.start_m, min(self.limit_m, base.length_m - self.start_m))

    def replace(self, **changes: object) -> DemoSettings:
        """A copy with ``changes``."""
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]


def cut_route(route: Route, start_m: float, length_m: float) -> Route:
    """An open route along ``length_m`` of ``route`` from arc length ``start_m``: its pose
    samples every 0.25 m as corner points with a tiny corner radius (so it follows the arcs of
    the original)."""
    if length_m <= 1.0:
        raise InputError(f"a cut route needs more than 1 m, got {length_m:.2f} m", field="limit_m")
    count = max(2, math.ceil(length_m / 0.25) + 1)
    points = [route.pose_at(start_m + length_m * i / (count - 1)) for i in range(count)]
    return Route(
        f"{route.name}-{start_m:g}+{length_m:g}m",
        [(p.x, p.y) for p in points],
        closed=False,
        corner_radius_m=0.01,
    )


def quick() -> DemoSettings:
    """``robotstack demo --quick``: the ~14 m quick route at VGA."""
    return DemoSettings()


def full() -> DemoSettings:
    """``robotstack demo``: the world's 49 m loop at VGA."""
    return DemoSettings(route_name="loop")
