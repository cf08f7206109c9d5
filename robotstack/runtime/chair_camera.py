"""A simulated camera carried by the simulated chair: closes the loop of ``navigate`` in the
simulator.

A ``sim:`` source alone drives its camera along the route whatever the chair does. With the Joy
Unit simulator peer on the bus (``can.simulator = true``), :class:`ChairCamera` renders instead
where the simulator's ground-truth pose is at the moment of the read, with the renderer and the
condition of the ``sim:`` source, so the chair sees what its own motion shows it.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from robotstack.clock import NS_PER_S, Clock
from robotstack.geometry import Pose2D
from robotstack.sim.conditions import Condition
from robotstack.sim.renderer import StereoRenderer
from robotstack.stereo import StereoCalibration, StereoFrame


class ChairCamera:
    """A :class:`~robotstack.stereo.StereoSource` rendering at ``pose()`` (world
    frame, read at each frame's exposure), stamped with ``clock``, at most ``fps`` frames per
    second. Keyword-only: ``renderer``, ``condition``, ``pose``, ``clock``, ``fps``."""

    def __init__(
        self,
        *,
        renderer: StereoRenderer,
        condition: Condition,
        pose: Callable[[], Pose2D],
        clock: Clock,
        fps: float,
    ) -> None:
        self.renderer = renderer
        self.condition = condition
        self._pose = pose
        self._clock = clock
        self._period_ns = round(NS_PER_S / fps)
        self._next_ns: int | None = None
        self._sequence = 0
        self._closed = threading.Event()

    @property
    def calibration(self) -> StereoCalibration:
        """Rectified intrinsics of the rendered frames."""
        return self.renderer.calibration

    def read(self) -> StereoFrame | None:
        """The next frame (waits for its period), ``None`` once closed."""
        if self._next_ns is not None:
            wait_ns = self._next_ns - self._clock.now_ns()
            if wait_ns > 0 and self._closed.wait(wait_ns / NS_PER_S):
                return None
        if self._closed.is_set():
            return None
        stamp_ns = self._clock.now_ns()
        self._next_ns = stamp_ns + self._period_ns
        frame = self.renderer.render(
            self._pose(), self.condition, stamp_ns=stamp_ns, sequence=self._sequence
        )
        self._sequence += 1
        return frame

    def close(self) -> None:
        """Stop delivering frames (safe to call twice, from any thread)."""
        self._closed.set()
