"""Recording and live view of a run with the Foxglove SDK: MCAP files and the WebSocket server.

Topics (all log times are stack-clock ns; the SDK's own clock is never used):

- ``/tf`` (foxglove.FrameTransforms): map→odom (the selector's correction) and odom→base_link.
- ``/localizer/<name>/pose`` (foxglove.PoseInFrame) and ``/localizer/<name>/status`` (JSON:
  status, quality, error) for every localizer.
- ``/selection`` (JSON): step status, selected map, valid set, v per map.
- ``/camera/left/compressed`` (foxglove.CompressedImage, JPEG, decimated) and
  ``/camera/left/calibration`` (foxglove.CameraCalibration).
- ``/cmd/commanded`` and ``/cmd/smoothed`` (JSON: v_mps, omega_radps).
- ``/can/frames`` (JSON: id, dlc, data hex, extended, error frame, original stamp in the
  interface's clock domain, direction rx/tx), ``/diagnostics`` (foxglove.Log: faults and state
  changes).

Each :class:`McapRecorder` has a Foxglove context of its own, so two recorders in one process
(tests) never mix channels. MCAP chunks are LZ4-compressed: the SDK compresses a chunk while
it holds the GIL, and zstd (its default) took about 5 ms a chunk with HD720 images at 15 Hz,
long enough to stall the control loop in another thread (``benchmarks/runtime_jitter.py
--record``); LZ4 takes a fraction of that, and JPEG payloads barely compress either way.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

import can
import cv2
import foxglove
from foxglove.channels import (
    CameraCalibrationChannel,
    CompressedImageChannel,
    FrameTransformsChannel,
    LogChannel,
    PoseInFrameChannel,
)
from foxglove.mcap import MCAPCompression, MCAPWriteOptions
from foxglove.messages import (
    CameraCalibration,
    CompressedImage,
    FrameTransform,
    FrameTransforms,
    Log,
    LogLevel,
    Pose,
    PoseInFrame,
    Quaternion,
    Timestamp,
    Vector3,
)
from foxglove.websocket import WebSocketServer

from robotstack.errors import ConfigError
from robotstack.estimate import PoseEstimate
from robotstack.geometry import Pose2D, yaw_to_quaternion
from robotstack.stereo import StereoFrame

BASE_FRAME = "base_link"
CAMERA_FRAME = "camera_left_optical"


class Recorder(Protocol):
    """What the runtime records; every method takes the stack-clock stamp of the data."""

    def estimate(self, estimate: PoseEstimate) -> None:
        """A localizer's estimate (any status)."""
        ...

    def transforms(
        self, stamp_ns: int, map_frame: str, map_to_odom: Pose2D | None, odom_to_base: Pose2D
    ) -> None:
        """The REP-105 chain map→odom→base_link."""
        ...

    def selection(self, stamp_ns: int, record: Mapping[str, Any]) -> None:
        """One selector step (status, selected, valid set, v per map)."""
        ...

    def image(self, frame: StereoFrame) -> None:
        """A camera frame (the recorder decimates)."""
        ...

    def command(
        self, stamp_ns: int, commanded: tuple[float, float], smoothed: tuple[float, float]
    ) -> None:
        """Follower output and the smoothed command sent to the drive (v m/s, omega rad/s)."""
        ...

    def can_frame(
        self,
        stamp_ns: int,
        arbitration_id: int,
        data: bytes,
        *,
        is_extended: bool,
        is_error: bool,
        original_stamp_ns: int | None = None,
        received: bool = True,
    ) -> None:
        """A raw CAN frame seen on the bus, stamped on the stack clock; ``original_stamp_ns`` is
        its stamp in the interface's own clock domain (SocketCAN: the kernel's wall clock;
        ``None`` when it has none, e.g. a sent frame), ``received`` False for a sent frame."""
        ...

    def diagnostic(self, stamp_ns: int, text: str, *, fault: bool) -> None:
        """A state change, warning or fault."""
        ...

    def close(self) -> None:
        """Finish the file; stop the live server."""
        ...


def _timestamp(stamp_ns: int) -> Timestamp:
    return Timestamp(sec=stamp_ns // 1_000_000_000, nsec=stamp_ns % 1_000_000_000)


def _pose(p: Pose2D) -> Pose:
    qx, qy, qz, qw = yaw_to_quaternion(p.yaw)
    return Pose(
        position=Vector3(x=p.x, y=p.y, z=0.0), orientation=Quaternion(x=qx, y=qy, z=qz, w=qw)
    )


def _transform(stamp_ns: int, parent: str, child: str, p: Pose2D) -> FrameTransform:
    qx, qy, qz, qw = yaw_to_quaternion(p.yaw)
    return FrameTransform(
        timestamp=_timestamp(stamp_ns),
        parent_frame_id=parent,
        child_frame_id=child,
        translation=Vector3(x=p.x, y=p.y, z=0.0),
        rotation=Quaternion(x=qx, y=qy, z=qz, w=qw),
    )


def _json_value(value: object) -> object:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {str(k): _json_value(v) for k, v in value.items()}
    if isinstance(value, Sequence) and not isinstance(value, str | bytes):
        return [_json_value(v) for v in value]
    return value


def _start_server(host: str, port: int, context: foxglove.Context) -> WebSocketServer:
    """The live view's WebSocket server on ``host:port``; a port that is taken or a host that
    cannot be bound is a :class:`ConfigError` naming ``--foxglove-host``/``--foxglove-port``."""
    try:
        return foxglove.start_server(name="robotstack", host=host, port=port, context=context)
    except RuntimeError as exc:  # the SDK reports every bind failure as a RuntimeError
        raise ConfigError(
            f"cannot serve the Foxglove live view on {host}:{port} ({exc}); "
            "choose a free port with --foxglove-port",
            source="--foxglove-port",
        ) from exc


class McapRecorder:
    """Writes an MCAP file (``path``) and/or serves the live Foxglove WebSocket (``live``),
    bound to ``host`` (127.0.0.1 unless told otherwise). Images are JPEG, one in
    ``image_every`` frames."""

    def __init__(
        self,
        path: str | Path | None,
        *,
        live: bool = False,
        host: str = "127.0.0.1",
        port: int = 8765,
        image_every: int = 5,
        jpeg_quality: int = 80,
    ) -> None:
        self._context = foxglove.Context()
        # The server first: a port that cannot be bound leaves no half-written file behind.
        self._server = _start_server(host, port, self._context) if live else None
        self._writer = (
            foxglove.open_mcap(
                Path(path),
                allow_overwrite=True,
                context=self._context,
                writer_options=MCAPWriteOptions(compression=MCAPCompression.Lz4),
            )
            if path is not None
            else None
        )
        self._image_every = max(1, image_every)
        self._jpeg_quality = jpeg_quality
        self._images_seen = 0
        self._calibration_sent = False
        ctx = self._context
        self._tf = FrameTransformsChannel("/tf", context=ctx)
        self._image = CompressedImageChannel("/camera/left/compressed", context=ctx)
        self._calibration = CameraCalibrationChannel("/camera/left/calibration", context=ctx)
        self._diagnostics = LogChannel("/diagnostics", context=ctx)
        self._json: dict[str, foxglove.Channel] = {}
        self._poses: dict[str, PoseInFrameChannel] = {}
        self.counts: dict[str, int] = {}

    def _count(self, topic: str) -> None:
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def _json_channel(self, topic: str) -> foxglove.Channel:
        channel = self._json.get(topic)
        if channel is None:
            channel = foxglove.Channel(topic, message_encoding="json", context=self._context)
            self._json[topic] = channel
        return channel

    def _log_json(self, topic: str, stamp_ns: int, payload: Mapping[str, object]) -> None:
        body = {"stamp_ns": stamp_ns, **{k: _json_value(v) for k, v in payload.items()}}
        self._json_channel(topic).log(body, log_time=stamp_ns)
        self._count(topic)

    def estimate(self, estimate: PoseEstimate) -> None:
        topic = f"/localizer/{estimate.source}/pose"
        if estimate.pose is not None:
            channel = self._poses.get(topic)
            if channel is None:
                channel = PoseInFrameChannel(topic, context=self._context)
                self._poses[topic] = channel
            channel.log(
                PoseInFrame(
                    timestamp=_timestamp(estimate.stamp_ns),
                    frame_id=estimate.frame,
                    pose=_pose(estimate.pose),
                ),
                log_time=estimate.stamp_ns,
            )
            self._count(topic)
        self._log_json(
            f"/localizer/{estimate.source}/status",
            estimate.stamp_ns,
            {
                "status": estimate.status.value,
                "frame": estimate.frame,
                "quality": estimate.quality,
                "error": estimate.error,
            },
        )

    def transforms(
        self, stamp_ns: int, map_frame: str, map_to_odom: Pose2D | None, odom_to_base: Pose2D
    ) -> None:
        items = [_transform(stamp_ns, "odom", BASE_FRAME, odom_to_base)]
        if map_to_odom is not None:
            items.insert(0, _transform(stamp_ns, map_frame, "odom", map_to_odom))
        self._tf.log(FrameTransforms(transforms=items), log_time=stamp_ns)
        self._count("/tf")

    def selection(self, stamp_ns: int, record: Mapping[str, Any]) -> None:
        self._log_json("/selection", stamp_ns, record)

    def image(self, frame: StereoFrame) -> None:
        self._images_seen += 1
        if not self._calibration_sent:
            c = frame.calibration
            self._calibration.log(
                CameraCalibration(
                    timestamp=_timestamp(frame.stamp_ns),
                    frame_id=CAMERA_FRAME,
                    width=c.width,
                    height=c.height,
                    distortion_model="plumb_bob",
                    D=[0.0] * 5,
                    K=[float(v) for v in c.K.ravel()],
                    R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                    P=[float(v) for v in c.P_left.ravel()],
                ),
                log_time=frame.stamp_ns,
            )
            self._count("/camera/left/calibration")
            self._calibration_sent = True
        if (self._images_seen - 1) % self._image_every:
            return
        ok, encoded = cv2.imencode(
            ".jpg", frame.left, [cv2.IMWRITE_JPEG_QUALITY, self._jpeg_quality]
        )
        if not ok:
            self.diagnostic(
                frame.stamp_ns, f"JPEG encoding failed for frame {frame.sequence}", fault=False
            )
            return
        self._image.log(
            CompressedImage(
                timestamp=_timestamp(frame.stamp_ns),
                frame_id=CAMERA_FRAME,
                data=encoded.tobytes(),
                format="jpeg",
            ),
            log_time=frame.stamp_ns,
        )
        self._count("/camera/left/compressed")

    def command(
        self, stamp_ns: int, commanded: tuple[float, float], smoothed: tuple[float, float]
    ) -> None:
        self._log_json(
            "/cmd/commanded", stamp_ns, {"v_mps": commanded[0], "omega_radps": commanded[1]}
        )
        self._log_json(
            "/cmd/smoothed", stamp_ns, {"v_mps": smoothed[0], "omega_radps": smoothed[1]}
        )

    def can_frame(
        self,
        stamp_ns: int,
        arbitration_id: int,
        data: bytes,
        *,
        is_extended: bool,
        is_error: bool,
        original_stamp_ns: int | None = None,
        received: bool = True,
    ) -> None:
        self._log_json(
            "/can/frames",
            stamp_ns,
            {
                "id": arbitration_id,
                "dlc": len(data),
                "data": data.hex(),
                "extended": is_extended,
                "error_frame": is_error,
                "original_stamp_ns": original_stamp_ns,
                "direction": "rx" if received else "tx",
            },
        )

    def diagnostic(self, stamp_ns: int, text: str, *, fault: bool) -> None:
        self._diagnostics.log(
            Log(
                timestamp=_timestamp(stamp_ns),
                level=LogLevel.Error if fault else LogLevel.Info,
                message=text,
                name="robotstack",
                file="",
                line=0,
            ),
            log_time=stamp_ns,
        )
        self._count("/diagnostics")

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        if self._server is not None:
            self._server.stop()
            self._server = None


def can_frame_listener(
    recorder: Recorder, lock: threading.Lock | None = None
) -> Callable[[can.Message, int, int | None], None]:
    """A Joy Unit driver frame listener (``JoyUnitDriver.add_frame_listener``) that records every
    frame with ``recorder`` (under ``lock`` when the recorder is shared between threads)."""

    def record(msg: can.Message, stamp_ns: int, original_stamp_ns: int | None) -> None:
        if lock is None:
            _record_frame(recorder, msg, stamp_ns, original_stamp_ns)
            return
        with lock:
            _record_frame(recorder, msg, stamp_ns, original_stamp_ns)

    return record


def _record_frame(
    recorder: Recorder, msg: can.Message, stamp_ns: int, original_stamp_ns: int | None
) -> None:
    recorder.can_frame(
        stamp_ns,
        msg.arbitration_id,
        bytes(msg.data),
        is_extended=msg.is_extended_id,
        is_error=msg.is_error_frame,
        original_stamp_ns=original_stamp_ns,
        received=msg.is_rx,
    )


class NullRecorder:
    """Records nothing (the default), and the base of recorders that keep only some channels."""

    def estimate(self, estimate: PoseEstimate) -> None:
        """Discard."""

    def transforms(
        self, stamp_ns: int, map_frame: str, map_to_odom: Pose2D | None, odom_to_base: Pose2D
    ) -> None:
        """Discard."""

    def selection(self, stamp_ns: int, record: Mapping[str, Any]) -> None:
        """Discard."""

    def image(self, frame: StereoFrame) -> None:
        """Discard."""

    def command(
        self, stamp_ns: int, commanded: tuple[float, float], smoothed: tuple[float, float]
    ) -> None:
        """Discard."""

    def can_frame(
        self,
        stamp_ns: int,
        arbitration_id: int,
        data: bytes,
        *,
        is_extended: bool,
        is_error: bool,
        original_stamp_ns: int | None = None,
        received: bool = True,
    ) -> None:
        """Discard."""

    def diagnostic(self, stamp_ns: int, text: str, *, fault: bool) -> None:
        """Discard."""

    def close(self) -> None:
        """Nothing to close."""
