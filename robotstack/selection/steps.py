"""Forming the selector's synchronous steps from asynchronous :class:`PoseEstimate` streams.

Each source's estimates go into an :class:`EstimateBuffer`; at a step stamp t the buffer gives one
estimate per source under a :class:`StepPolicy`:

- ``LATEST``: the newest estimate stamped <= t, whatever its status. The selector then rejects it
  as stale when it is older than ``max_age_s``.
- ``INTERPOLATE``: when OK estimates bracket t (a <= t <= b) no further apart than the max age
  (b - a <= max age), the pose linearly interpolated at t (yaw along the shorter arc), stamped t;
  otherwise the same as ``LATEST``. A wider bracket is a gap: interpolating across it would
  invent poses the localizer never gave, and the stamps a source yields would run back when a
  step inside the gap interpolates and a later one falls back to the older pose. A bracket
  across a jump is treated the same (``LATEST``) when a reference stream (the odometry) is
  given: the later pose lies ``jump_m`` or more from the earlier one carried to its stamp by
  the reference's motion (a relocalization), so a pose between them is neither of the two the
  localizer gave. Offline replay has the bracketing pose; online it arrives one frame later,
  so the runtime uses ``LATEST``.
"""

from __future__ import annotations

import bisect
import enum
import math
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass

from robotstack.errors import InputError
from robotstack.estimate import PoseEstimate, Status
from robotstack.tum import Trajectory


class StepPolicy(enum.Enum):
    """How a step's pose is taken from a stream."""

    LATEST = "latest"
    INTERPOLATE = "interpolate"


class EstimateBuffer:
    """Estimates of one source in strictly increasing stamp order."""

    def __init__(self, source: str, estimates: Iterable[PoseEstimate] = ()) -> None:
        self.source = source
        self._stamps: list[int] = []
        self._estimates: list[PoseEstimate] = []
        for estimate in estimates:
            self.append(estimate)

    @staticmethod
    def from_trajectory(trajectory: Trajectory, *, source: str, frame: str) -> EstimateBuffer:
        """OK estimates of the planar projection of a TUM trajectory."""
        return EstimateBuffer(
            source,
            (
                PoseEstimate(int(stamp), source, frame, Status.OK, pose)
                for stamp, pose in zip(trajectory.stamps_ns, trajectory.poses2d(), strict=True)
            ),
        )

    def __len__(self) -> int:
        return len(self._stamps)

    def append(self, estimate: PoseEstimate) -> None:
        """Add the next estimate; its stamp must lie after the last one's."""
        if estimate.source != self.source:
            raise InputError(
                f"estimate from {estimate.source!r} appended to the stream of {self.source!r}",
                source=self.source,
                field="source",
            )
        if self._stamps and estimate.stamp_ns <= self._stamps[-1]:
            raise InputError(
                f"stamp {estimate.stamp_ns} ns does not increase (last {self._stamps[-1]} ns)",
                source=self.source,
                field="stamp_ns",
            )
        self._stamps.append(estimate.stamp_ns)
        self._estimates.append(estimate)

    def discard_before(self, stamp_ns: int) -> None:
        """Drop estimates no step at or after ``stamp_ns`` can use (keeps the newest one
        stamped <= ``stamp_ns``)."""
        keep_from = max(bisect.bisect_right(self._stamps, stamp_ns) - 1, 0)
        del self._stamps[:keep_from]
        del self._estimates[:keep_from]

    def sample(
        self,
        stamp_ns: int,
        policy: StepPolicy,
        max_age_ns: int,
        *,
        reference: EstimateBuffer | None = None,
        jump_m: float = math.inf,
    ) -> PoseEstimate | None:
        """This source's estimate for the step at ``stamp_ns``; ``None`` when nothing is
        stamped at or before it. With a ``reference`` (frame: its own, e.g. ``odom``), an
        interpolation also needs the bracketing poses to agree with the reference's motion
        between their stamps to within ``jump_m`` (m); where that cannot be checked (no
        reference pose at either stamp) it falls back to the earlier pose as well."""
        index = bisect.bisect_right(self._stamps, stamp_ns)
        if index == 0:
            return None
        before = self._estimates[index - 1]
        if policy is StepPolicy.LATEST or before.stamp_ns == stamp_ns or index == len(self):
            return before
        after = self._estimates[index]
        if (
            before.pose is None
            or after.pose is None
            or not (before.ok and after.ok)
            or after.stamp_ns - before.stamp_ns > max_age_ns
            or (reference is not None and _jumps(before, after, reference, max_age_ns, jump_m))
        ):
            return before
        fraction = (stamp_ns - before.stamp_ns) / (after.stamp_ns - before.stamp_ns)
        return PoseEstimate(
            stamp_ns,
            self.source,
            before.frame,
            Status.OK,
            before.pose.interpolate(after.pose, fraction),
        )


def _jumps(
    before: PoseEstimate,
    after: PoseEstimate,
    reference: EstimateBuffer,
    max_age_ns: int,
    jump_m: float,
) -> bool:
    """Whether ``after`` lies ``jump_m`` (m) or more from ``before`` carried to its stamp by
    the reference's motion between the two stamps (``True`` also when the reference has no
    pose at either stamp: the bracket is not known to be free of a jump)."""
    assert before.pose is not None and after.pose is not None
    start = reference.sample(before.stamp_ns, StepPolicy.INTERPOLATE, max_age_ns)
    end = reference.sample(after.stamp_ns, StepPolicy.INTERPOLATE, max_age_ns)
    if (
        start is None
        or end is None
        or start.pose is None
        or end.pose is None
        or start.stamp_ns != before.stamp_ns
        or end.stamp_ns != after.stamp_ns
    ):
        return True
    return (before.pose @ end.pose.relative_to(start.pose)).distance_to(after.pose) >= jump_m


@dataclass(frozen=True, slots=True)
class Step:
    """The inputs of one selector step: stamp (ns), map estimates by name (absent maps left
    out) and the interoceptive estimate (``None`` when absent)."""

    stamp_ns: int
    maps: Mapping[str, PoseEstimate]
    odom: PoseEstimate | None


def form_steps(
    stamps_ns: Iterable[int],
    *,
    odom: EstimateBuffer,
    maps: Mapping[str, EstimateBuffer],
    policy: StepPolicy,
    max_age_ns: int,
    jump_m: float | None = None,
) -> Iterator[Step]:
    """One :class:`Step` per stamp, sampled from the buffers under ``policy``; with ``jump_m``
    (m), a map's pose is not interpolated across a jump of that size or more against the
    odometry's motion (see the module docstring)."""
    reference, limit = (None, math.inf) if jump_m is None else (odom, jump_m)
    for stamp in stamps_ns:
        sampled = {
            name: buf.sample(stamp, policy, max_age_ns, reference=reference, jump_m=limit)
            for name, buf in maps.items()
        }
        yield Step(
            stamp,
            {name: est for name, est in sampled.items() if est is not None},
            odom.sample(stamp, policy, max_age_ns),
        )
