"""Run-time isolation of localizers: a localizer that raises, or returns something that is not a
valid estimate of its own, yields LOST with the error kept; the rest of the stack goes on."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

from robotstack.errors import RobotstackError
from robotstack.estimate import PoseEstimate, Status
from robotstack.geometry import Pose2D, is_finite_pose
from robotstack.localizer_contract import Localizer, LocalizerKind


class IsolatedLocalizer:
    """Wraps one localizer instance.

    ``errors`` counts failed updates, ``last_error`` keeps the newest failure text, and
    ``last_estimate`` the newest estimate returned (LOST ones included).
    """

    def __init__(
        self, localizer: Localizer, *, kind: LocalizerKind, inputs: tuple[str, ...]
    ) -> None:
        self.inner = localizer
        self.kind = kind
        self.inputs = inputs
        self.errors = 0
        self.updates = 0
        self.last_error: str | None = None
        self.last_estimate: PoseEstimate | None = None

    @property
    def name(self) -> str:
        """The wrapped localizer's instance name."""
        return self.inner.name

    @property
    def frame(self) -> str:
        """The wrapped localizer's parent frame."""
        return self.inner.frame

    def update(self, stamp_ns: int, inputs: Mapping[str, object]) -> PoseEstimate:
        """Call the localizer with only its declared inputs; never raises."""
        self.updates += 1
        wanted = {key: value for key, value in inputs.items() if key in self.inputs}
        try:
            estimate = self.inner.update(stamp_ns, wanted)
            self._check(estimate, stamp_ns)
        except Exception as exc:  # isolation: any failure of a plugin becomes LOST, counted
            self.errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            estimate = PoseEstimate(
                stamp_ns, self.name, self.frame, Status.LOST, error=self.last_error
            )
        self.last_estimate = estimate
        return estimate

    def lost(self, stamp_ns: int, error: str) -> PoseEstimate:
        """A LOST estimate at ``stamp_ns`` without calling the localizer (an input it needs
        failed: ``error`` says why); kept as :attr:`last_estimate`, not counted as its error."""
        self.last_estimate = PoseEstimate(stamp_ns, self.name, self.frame, Status.LOST, error=error)
        return self.last_estimate

    @property
    def T_map_base(self) -> NDArray[np.float64] | None:
        """The full 3D pose (4×4 map→base_link, m) of the last estimate when it was OK and the
        localizer keeps one (a ``T_map_base`` attribute, as the visual localizer has); else
        ``None``."""
        if self.last_estimate is None or not self.last_estimate.ok:
            return None
        pose = getattr(self.inner, "T_map_base", None)
        return pose if isinstance(pose, np.ndarray) and pose.shape == (4, 4) else None

    def reset(self, initial_pose: Pose2D | None = None) -> None:
        """Reset the wrapped localizer; a failing reset is recorded like a failing update."""
        try:
            self.inner.reset(initial_pose)
        except Exception as exc:  # isolation, as in update
            self.errors += 1
            self.last_error = f"reset: {type(exc).__name__}: {exc}"

    def _check(self, estimate: object, stamp_ns: int) -> None:
        if not isinstance(estimate, PoseEstimate):
            raise RobotstackError(f"update returned {type(estimate).__name__}, not PoseEstimate")
        if estimate.source != self.name or estimate.frame != self.frame:
            raise RobotstackError(
                f"estimate names source {estimate.source!r} frame {estimate.frame!r}, expected "
                f"{self.name!r} {self.frame!r}"
            )
        if estimate.stamp_ns > stamp_ns:
            raise RobotstackError(f"estimate stamped {estimate.stamp_ns} ns lies in the future")
        if estimate.status is Status.OK and not is_finite_pose(estimate.pose):
            raise RobotstackError(f"OK estimate with a pose that is not finite: {estimate.pose!r}")
