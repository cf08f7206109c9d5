"""The built-in ``zenoh-remote`` localizer: estimates computed on another machine, received over
Zenoh (key ``robotstack/@v1/<robot>/remote/<name>/pose``), enter the selector like any other.

Configuration::

    [[localizer]]
    plugin = "zenoh-remote"
    name = "lidar"               # the remote localizer's name in the key space
    robot = "chair1"
    connect = ["tls/192.0.2.10:7447"]   # and/or listen = [...]
    max_age_s = 0.3
    zenoh_config = "zenoh-chair.json5"  # optional, defaults to the robot file's [zenoh] config

``zenoh_config`` is a Zenoh configuration file (JSON5: TLS, user/password, access control),
resolved against the robot file's folder and merged over the stack's safe defaults
(:func:`robotstack.zenoh_session.open_session`); ``listen``/``connect`` override its endpoints.

It is updated at each localization step (it declares the ``stereo_frame`` input for its timing
and ignores the frame). Remote stamps are mapped into the stack clock at receipt (never trusted
across clock domains); an estimate older than ``max_age_s`` on the stack clock is LOST, so the
selector's staleness rules hold whatever the network does.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping
from dataclasses import replace
from typing import Any

from robotstack import hookimpl
from robotstack.clock import StampMapper, seconds_to_ns
from robotstack.errors import ConfigError, InputError
from robotstack.estimate import PoseEstimate
from robotstack.geometry import Pose2D
from robotstack.keyspace import key
from robotstack.localizer_contract import (
    STEREO_FRAME,
    LocalizerContext,
    LocalizerKind,
    LocalizerSpec,
    RegisterLocalizer,
)
from robotstack.payloads.v1 import decode_estimate
from robotstack.ranges import POSITIVE, check_value
from robotstack.zenoh_session import open_session


def _endpoints(spec: LocalizerSpec, name: str) -> list[str]:
    value = spec.options.get(name, [])
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ConfigError("must be a list of endpoint strings", source=spec.source, field=name)
    return list(value)


class ZenohRemoteLocalizer:
    """Hands the newest remote estimate to the stack, in the stack clock."""

    def __init__(
        self, spec: LocalizerSpec, context: LocalizerContext, session: Any | None = None
    ) -> None:
        self._name = spec.name
        robot = spec.options.get("robot")
        if not isinstance(robot, str):
            raise ConfigError("needs the robot name", source=spec.source, field="robot")
        max_age = spec.options.get("max_age_s", 0.3)
        check_value(max_age, POSITIVE, "max_age_s", source=spec.source)
        self._max_age_ns = seconds_to_ns(float(max_age))
        self._clock = context.clock
        self._mapper = StampMapper()
        self._lock = threading.Lock()
        self._latest: PoseEstimate | None = None
        self.rejected = 0
        self._frame: str | None = None
        config_file = spec.path_option("zenoh_config") if "zenoh_config" in spec.options else None
        self._session = session or open_session(
            listen=_endpoints(spec, "listen"),
            connect=_endpoints(spec, "connect"),
            config_file=config_file,
        )
        self._owns_session = session is None
        self._subscriber = self._session.declare_subscriber(
            key(robot, "remote", spec.name, "pose"), self._on_sample
        )

    @property
    def name(self) -> str:
        return self._name

    @property
    def frame(self) -> str:
        return self._frame or "map"

    def _on_sample(self, sample: Any) -> None:
        received = self._clock.now_ns()
        try:
            estimate = decode_estimate(sample.payload.to_bytes(), where=str(sample.key_expr))
        except InputError:
            self.rejected += 1
            return
        mapped = self._mapper.map(estimate.stamp_ns, received)
        with self._lock:
            self._frame = self._frame or estimate.frame
            if estimate.frame != self._frame:
                self.rejected += 1
                return
            self._latest = replace(estimate, stamp_ns=mapped, source=self._name)

    def update(self, stamp_ns: int, inputs: Mapping[str, object]) -> PoseEstimate:
        """The newest remote estimate, or LOST when none arrived within ``max_age_s``."""
        with self._lock:
            latest = self._latest
        if latest is None:
            return PoseEstimate.lost(stamp_ns, self._name, self.frame, "no remote estimate yet")
        if stamp_ns - latest.stamp_ns > self._max_age_ns or latest.stamp_ns > stamp_ns:
            return PoseEstimate.lost(stamp_ns, self._name, self.frame, "remote estimate stale")
        return latest

    def reset(self, initial_pose: Pose2D | None = None) -> None:
        """Forget the last remote estimate."""
        with self._lock:
            self._latest = None

    def close(self) -> None:
        """Undeclare the subscriber (and close the session it opened)."""
        self._subscriber.undeclare()
        if self._owns_session:
            self._session.close()


@hookimpl
def robotstack_register_localizers(register: RegisterLocalizer) -> None:
    """Register ``zenoh-remote``."""
    register(
        "zenoh-remote",
        ZenohRemoteLocalizer,
        kind=LocalizerKind.MAP,
        inputs=(STEREO_FRAME,),
        description="estimates of a localizer on another machine, received over Zenoh",
    )
