"""Recording and live view of a run with the Foxglove SDK: MCAP files and the WebSocket server.

Every recorder takes :mod:`~robotstack.runtime.records` (one ``record(...)`` call per datum)
and is closed once. Topics:

- ``/tf`` (foxglove.FrameTransforms): map→odom (the selector's correction; identity until the
  first one, so the ``map`` frame exists from the start) and odom→base_link.
- ``/tf_static`` (foxglove.FrameTransforms, latched): base_link→camera_left_optical.
- ``/localizer/<name>/pose`` (foxglove.PoseInFrame) and ``/localizer/<name>/status`` (JSON).
- ``/selection`` (JSON): step status, selected map, valid set, v per map, stamps.
- ``/camera/left/compressed`` (foxglove.CompressedImage, JPEG, decimated) and
  ``/camera/left/calibration`` (foxglove.CameraCalibration, latched).
- ``/cmd/commanded`` and ``/cmd/smoothed`` (JSON: v_m_s, omega_rad_s).
- ``/can/frames`` (JSON), ``/diagnostics`` (foxglove.Log: faults and state changes).
- ``/imu`` (JSON, one message per sample: stamps, gyro rad/s, accelerometer m/s², IMU frame;
  Foxglove has no IMU schema), when the run has an IMU or ``zed2 imu --record`` writes it.
- ``/scene`` (foxglove.SceneUpdate: the reference line), ``/map/<name>/keyframes``
  (foxglove.PosesInFrame) and ``/map/<name>/points`` (foxglove.PointCloud), all latched.

Each JSON channel has its JSON Schema (:mod:`~robotstack.runtime.json_channels`).

Time: log times are ns since the Unix epoch: the stack clock's reading plus the offset between
the injected wall clock and the stack clock, both read once when the recorder opens (written
as the ``time`` metadata record). A record's log time is when the stack had it
(:attr:`records.EstimateRecord.log_ns` and the like), never earlier than the record written
before it (producer threads race by microseconds), so log times never decrease in a file. The
data's own stamp, in the same time base, is the message's ``timestamp`` (and ``stamp_ns``,
stack clock, in JSON payloads). The SDK writes each message's publish time equal to its log
time: it has no way to set it.

Latched channels: a live client that subscribes late gets the newest message of each at once
(re-sent on subscription; the MCAP file then holds that message again).

Each :class:`McapRecorder` has a Foxglove context of its own, so two recorders in one process
(tests) never mix channels. MCAP chunks are LZ4-compressed: the SDK compresses a chunk while
it holds the GIL, and zstd (its default) took about 5 ms a chunk with HD720 images at 15 Hz,
long enough to stall the control loop in another thread (``benchmarks/runtime_jitter.py
--record``); LZ4 takes a fraction of that, and JPEG payloads barely compress either way.
"""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Callable, Mapping, Sequence
from datetime import UTC, datetime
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
    PointCloudChannel,
    PoseInFrameChannel,
    PosesInFrameChannel,
    SceneUpdateChannel,
)
from foxglove.mcap import MCAPCompression, MCAPWriteOptions
from foxglove.messages import (
    CameraCalibration,
    CompressedImage,
    FrameTransforms,
    Log,
    LogLevel,
    PoseInFrame,
)

from robotstack.clock import Clock
from robotstack.geometry import Pose2D
from robotstack.runtime import json_channels
from robotstack.runtime.foxglove_messages import (
    BASE_FRAME,
    CAMERA_FRAME,
    ODOM_FRAME,
    keyframe_poses,
    point_cloud,
    pose2d,
    route_scene,
    timestamp,
    transform2d,
    transform_matrix,
)
from robotstack.runtime.live_view import Latch, start_server
from robotstack.runtime.records import (
    CanFrameRecord,
    CommandRecord,
    DiagnosticRecord,
    EstimateRecord,
    ImageRecord,
    ImuRecord,
    Record,
    RunInfoRecord,
    SceneRecord,
    SelectionRecord,
    TransformsRecord,
)


class Recorder(Protocol):
    """What the runtime records into: one :data:`~robotstack.runtime.records.Record` at a
    time, in the order the recorder is to write them; closed once."""

    def record(self, record: Record) -> None:
        """Take one record (any kind; a recorder ignores the kinds it does not keep)."""
        ...

    def close(self) -> None:
        """Finish the file; stop the live server."""
        ...


class NullRecorder:
    """Records nothing (the default), and the base of recorders that keep only some kinds."""

    def record(self, record: Record) -> None:
        """Discard."""

    def close(self) -> None:
        """Nothing to close."""


def can_frame_listener(
    recorder: Recorder, clock: Clock, lock: threading.Lock | None = None
) -> Callable[[can.Message, int, int | None], None]:
    """A Joy Unit driver frame listener (``JoyUnitDriver.add_frame_listener``) that records every
    frame with ``recorder``, logged when the listener saw it on ``clock`` (under ``lock`` when
    the recorder is shared between threads)."""

    def listen(msg: can.Message, stamp_ns: int, original_stamp_ns: int | None) -> None:
        record = CanFrameRecord(clock.now_ns(), msg, stamp_ns, original_stamp_ns)
        if lock is None:
            recorder.record(record)
            return
        with lock:
            recorder.record(record)

    return listen


_IDENTITY = Pose2D(0.0, 0.0, 0.0)


def _schema_text(schema: Mapping[str, Any]) -> str:
    """A JSON Schema as the text the SDK stores (compact, keys in order)."""
    return json.dumps(schema, separators=(",", ":"))


def _json_value(value: object) -> object:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {str(k): _json_value(v) for k, v in value.items()}
    if isinstance(value, Sequence) and not isinstance(value, str | bytes):
        return [_json_value(v) for v in value]
    return value


class _Loggable(Protocol):
    """A Foxglove SDK channel of one message type."""

    def log(self, message: Any, *, log_time: int | None = None, sink_id: int | None = None) -> None:
        """Log ``message`` at ``log_time`` (ns since the epoch)."""
        ...


def _logger(channel: _Loggable, message: object) -> Callable[[int], None]:
    """Logs ``message`` on ``channel`` at the log time it is called with (a latched message)."""

    def log(log_time: int) -> None:
        channel.log(message, log_time=log_time)

    return log


class McapRecorder:
    """Writes an MCAP file (``path``) and/or serves the live Foxglove WebSocket (``live``),
    bound to ``host`` (127.0.0.1 unless told otherwise). ``clock`` is the stack clock the
    records are stamped on; ``wall_clock`` (ns since the epoch) is read once, now, to date the
    recording (see the module docstring). Images are JPEG, one in ``image_every`` frames."""

    def __init__(
        self,
        path: str | Path | None,
        *,
        clock: Clock,
        wall_clock: Clock,
        live: bool = False,
        host: str = "127.0.0.1",
        port: int = 8765,
        image_every: int = 5,
        jpeg_quality: int = 80,
    ) -> None:
        stack_start_ns = clock.now_ns()
        wall_start_ns = wall_clock.now_ns()
        #: Added to a stack-clock stamp to give the recording's time (ns since the epoch).
        self.offset_ns = wall_start_ns - stack_start_ns
        self._lock = threading.Lock()  # the writer thread and the live server's callbacks
        self._last_log_ns = wall_start_ns
        self._latched: dict[str, Callable[[int], None]] = {}
        self._context = foxglove.Context()
        # The server first: a port that cannot be bound leaves no half-written file behind.
        self._server = start_server(host, port, self._context, Latch(self.resend)) if live else None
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
        if self._writer is not None:
            self._writer.write_metadata(
                "time",
                {
                    "start_utc": datetime.fromtimestamp(wall_start_ns / 1e9, UTC).isoformat(),
                    "wall_start_ns": str(wall_start_ns),
                    "stack_start_ns": str(stack_start_ns),
                    "offset_ns": str(self.offset_ns),
                    "note": "log time = stack-clock ns + offset_ns",
                },
            )
        self._image_every = max(1, image_every)
        self._jpeg_quality = jpeg_quality
        self._images_seen = 0
        ctx = self._context
        self._tf = FrameTransformsChannel("/tf", context=ctx)
        self._tf_static = FrameTransformsChannel("/tf_static", context=ctx)
        self._image = CompressedImageChannel("/camera/left/compressed", context=ctx)
        self._calibration = CameraCalibrationChannel("/camera/left/calibration", context=ctx)
        self._diagnostics = LogChannel("/diagnostics", context=ctx)
        self._scene = SceneUpdateChannel("/scene", context=ctx)
        self._json: dict[str, foxglove.Channel] = {}
        self._poses: dict[str, PoseInFrameChannel] = {}
        self._map_channels: dict[str, _Loggable] = {}
        self.counts: dict[str, int] = {}

    # -- time ---------------------------------------------------------------------------------

    def _stamp(self, stack_ns: int) -> int:
        """A stack-clock stamp in the recording's time base."""
        return stack_ns + self.offset_ns

    def _log_time(self, log_ns: int) -> int:
        log_time = max(self._stamp(log_ns), self._last_log_ns)
        self._last_log_ns = log_time
        return log_time

    # -- channels -----------------------------------------------------------------------------

    def _count(self, topic: str) -> None:
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def _log_json(
        self,
        topic: str,
        schema: dict[str, Any],
        log_time: int,
        stamp_ns: int,
        payload: Mapping[str, object],
    ) -> None:
        channel = self._json.get(topic)
        if channel is None:
            channel = foxglove.Channel(
                topic,
                message_encoding="json",
                schema=foxglove.Schema(
                    name=str(schema["title"]),
                    encoding="jsonschema",
                    data=_schema_text(schema).encode(),
                ),
                context=self._context,
            )
            self._json[topic] = channel
        body = {"stamp_ns": stamp_ns, **{k: _json_value(v) for k, v in payload.items()}}
        channel.log(body, log_time=log_time)
        self._count(topic)

    def _latch(self, topic: str, log: Callable[[int], None], log_time: int) -> None:
        """Log a latched message now and keep it for clients that subscribe later."""
        self._latched[topic] = log
        log(log_time)
        self._count(topic)

    def resend(self, topic: str) -> None:
        """Log ``topic``'s latched message again (a live client subscribed to it); nothing when
        the topic is not latched or has no message yet."""
        with self._lock:
            log = self._latched.get(topic)
            if log is not None:
                log(self._last_log_ns)

    # -- records ------------------------------------------------------------------------------

    def record(self, record: Record) -> None:
        with self._lock:
            log_time = self._log_time(record.log_ns)
            match record:
                case EstimateRecord():
                    self._estimate(record, log_time)
                case TransformsRecord():
                    self._transforms(record, log_time)
                case SelectionRecord():
                    self._log_json(
                        "/selection",
                        json_channels.SELECTION,
                        log_time,
                        record.stamp_ns,
                        record.fields,
                    )
                case ImageRecord():
                    self._image_record(record, log_time)
                case CommandRecord():
                    self._command(record, log_time)
                case CanFrameRecord():
                    self._can_frame(record, log_time)
                case ImuRecord():
                    for row in record.rows:
                        stamp = row["stamp_ns"]
                        assert isinstance(stamp, int)
                        fields = {k: v for k, v in row.items() if k != "stamp_ns"}
                        self._log_json("/imu", json_channels.IMU, log_time, stamp, fields)
                case DiagnosticRecord():
                    self._diagnostic(record.log_ns, record.text, record.fault, log_time)
                case SceneRecord():
                    self._scene_record(record, log_time)
                case RunInfoRecord():
                    self._run_info(record, log_time)

    def _estimate(self, record: EstimateRecord, log_time: int) -> None:
        estimate = record.estimate
        topic = f"/localizer/{estimate.source}/pose"
        if estimate.pose is not None:
            channel = self._poses.get(topic)
            if channel is None:
                channel = PoseInFrameChannel(topic, context=self._context)
                self._poses[topic] = channel
            channel.log(
                PoseInFrame(
                    timestamp=timestamp(self._stamp(estimate.stamp_ns)),
                    frame_id=estimate.frame,
                    pose=pose2d(estimate.pose),
                ),
                log_time=log_time,
            )
            self._count(topic)
        self._log_json(
            f"/localizer/{estimate.source}/status",
            json_channels.LOCALIZER_STATUS,
            log_time,
            estimate.stamp_ns,
            {
                "status": estimate.status.value,
                "frame": estimate.frame,
                "quality": estimate.quality,
                "error": estimate.error,
            },
        )

    def _transforms(self, record: TransformsRecord, log_time: int) -> None:
        stamp = self._stamp(record.stamp_ns)
        map_to_odom = record.map_to_odom if record.map_to_odom is not None else _IDENTITY
        items = [
            transform2d(stamp, record.map_frame, ODOM_FRAME, map_to_odom),
            transform2d(stamp, ODOM_FRAME, BASE_FRAME, record.odom_to_base),
        ]
        self._tf.log(FrameTransforms(transforms=items), log_time=log_time)
        self._count("/tf")

    def _image_record(self, record: ImageRecord, log_time: int) -> None:
        frame = record.frame
        stamp = self._stamp(frame.stamp_ns)
        self._images_seen += 1
        if self._images_seen == 1:
            c = frame.calibration
            calibration = CameraCalibration(
                timestamp=timestamp(stamp),
                frame_id=CAMERA_FRAME,
                width=c.width,
                height=c.height,
                distortion_model="plumb_bob",
                D=[0.0] * 5,
                K=[float(v) for v in c.K.ravel()],
                R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                P=[float(v) for v in c.P_left.ravel()],
            )
            self._latch(
                "/camera/left/calibration", _logger(self._calibration, calibration), log_time
            )
        if (self._images_seen - 1) % self._image_every:
            return
        ok, encoded = cv2.imencode(
            ".jpg", frame.left, [cv2.IMWRITE_JPEG_QUALITY, self._jpeg_quality]
        )
        if not ok:
            self._diagnostic(
                record.log_ns, f"JPEG encoding failed for frame {frame.sequence}", False, log_time
            )
            return
        self._image.log(
            CompressedImage(
                timestamp=timestamp(stamp),
                frame_id=CAMERA_FRAME,
                data=encoded.tobytes(),
                format="jpeg",
            ),
            log_time=log_time,
        )
        self._count("/camera/left/compressed")

    def _command(self, record: CommandRecord, log_time: int) -> None:
        for topic, (v, omega) in (
            ("/cmd/commanded", record.commanded),
            ("/cmd/smoothed", record.smoothed),
        ):
            self._log_json(
                topic,
                json_channels.COMMAND,
                log_time,
                record.log_ns,
                {"v_m_s": v, "omega_rad_s": omega},
            )

    def _can_frame(self, record: CanFrameRecord, log_time: int) -> None:
        msg = record.message
        data = bytes(msg.data)
        self._log_json(
            "/can/frames",
            json_channels.CAN_FRAME,
            log_time,
            record.stamp_ns,
            {
                "id": msg.arbitration_id,
                "dlc": len(data),
                "data": data.hex(),
                "extended": msg.is_extended_id,
                "error_frame": msg.is_error_frame,
                "original_stamp_ns": record.original_stamp_ns,
                "direction": "rx" if msg.is_rx else "tx",
            },
        )

    def _diagnostic(self, stamp_ns: int, text: str, fault: bool, log_time: int) -> None:
        self._diagnostics.log(
            Log(
                timestamp=timestamp(self._stamp(stamp_ns)),
                level=LogLevel.Error if fault else LogLevel.Info,
                message=text,
                name="robotstack",
                file="",
                line=0,
            ),
            log_time=log_time,
        )
        self._count("/diagnostics")

    def _scene_record(self, record: SceneRecord, log_time: int) -> None:
        stamp = self._stamp(record.log_ns)
        frame = record.map_frame
        if record.T_base_cam is not None:
            static = FrameTransforms(
                transforms=[transform_matrix(stamp, BASE_FRAME, CAMERA_FRAME, record.T_base_cam)]
            )
            self._latch("/tf_static", _logger(self._tf_static, static), log_time)
        route = route_scene(stamp, frame, record.reference_line)
        self._latch("/scene", _logger(self._scene, route), log_time)
        for name, scene in record.maps.items():
            keyframes = f"/map/{name}/keyframes"
            points = f"/map/{name}/points"
            if keyframes not in self._map_channels:
                self._map_channels[keyframes] = PosesInFrameChannel(
                    keyframes, context=self._context
                )
                self._map_channels[points] = PointCloudChannel(points, context=self._context)
            poses = keyframe_poses(stamp, frame, scene.keyframes)
            cloud = point_cloud(stamp, frame, scene.points)
            self._latch(keyframes, _logger(self._map_channels[keyframes], poses), log_time)
            self._latch(points, _logger(self._map_channels[points], cloud), log_time)

    def _run_info(self, record: RunInfoRecord, log_time: int) -> None:
        if self._writer is None:
            return
        for name, values in record.metadata.items():
            self._writer.write_metadata(name, dict(values))
        for name, (media_type, data) in record.attachments.items():
            self._writer.attach(
                log_time=log_time,
                create_time=log_time,
                name=name,
                media_type=media_type,
                data=data,
            )

    def close(self) -> None:
        with self._lock:
            if self._writer is not None:
                self._writer.close()
                self._writer = None
            server, self._server = self._server, None
        if server is not None:
            server.stop()
