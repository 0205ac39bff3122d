"""The Foxglove views of the device streams: hand, tools, jaw, IMU status.

:class:`FoxgloveViews` turns device samples into the messages Foxglove's
panels show, and hands each to an *emitter*: the session writer (file and
live view) or :class:`LivePublisher` (live view only, during teleop).

Topics: ``/glove/tf`` (``foxglove.FrameTransforms``, the hand skeleton),
``/glove/bones`` (``foxglove.SceneUpdate``, a bone per segment),
``/glove/imus`` (each IMU's validity and calibration, JSON),
``/polaris/<tool>/pose`` (``foxglove.PoseInFrame``, in the camera frame
``polaris``) and ``/jaw`` (the jaw angle, ``handtool.jaw``).
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from ..hand import HandModel
from ._codec import encode, foxglove_time
from ._foxglove import (
    GloveSkeleton,
    mounts_from_static_pose,
    polaris_messages,
    polaris_tools,
)
from ._proto import StreamCodec
from ._schemas import FOXGLOVE_SCHEMAS, MESSAGE_ENCODING, SCHEMA_ENCODING, schema_bytes

__all__ = [
    "Emitter",
    "FoxgloveViews",
    "LivePublisher",
    "Message",
    "foxglove_schema",
    "jaw_calibration_of",
]

_SCHEMAS_BY_TYPE: dict[type, Any] = {}


def foxglove_schema(cls: type) -> Any:
    """The protobuf schema of a ``foxglove.messages`` type (asked once)."""
    schema = _SCHEMAS_BY_TYPE.get(cls)
    if schema is None:
        schema = _SCHEMAS_BY_TYPE[cls] = cls.get_schema()  # type: ignore[attr-defined]
    return schema


def jaw_calibration_of(calibration: Any) -> Any:
    """A jaw calibration that turns counts into degrees, or None."""
    if calibration is None or callable(getattr(calibration, "apply", None)):
        return calibration
    if isinstance(calibration, Mapping) and "angles_deg" in calibration:
        from ..calibration import JawCalibration

        try:
            return JawCalibration.from_dict(dict(calibration))
        except Exception:  # stored as given; only the /jaw view is missing
            return None
    return None


class Message(NamedTuple):
    """One encoded message and the channel it goes on, as an :class:`Emitter` sends it."""

    topic: str
    host_ns: int
    data: bytes
    #: ``schema_name``, ``schema_encoding``, ``schema_data``,
    #: ``message_encoding`` and ``metadata``: what ``LiveView.channel`` takes.
    channel: dict[str, Any]
    sequence: int = 0
    record: bool = True  # False: to a live view only


class Emitter:
    """Where :class:`FoxgloveViews` sends its messages: the file, a live view, or both.

    A subclass says where one encoded message goes (``_send``); :meth:`emit`
    and the ``emit_*`` methods encode a message and name its channel, the
    same way for every emitter, so that what is seen live is what is
    recorded.
    """

    @property
    def wants_live(self) -> bool:
        """Whether a live view takes messages (views then run at full rate)."""
        return True

    def emit(
        self,
        topic: str,
        host_ns: int,
        data: bytes,
        *,
        sequence: int = 0,
        record: bool = True,
        schema_name: str,
        schema_encoding: str,
        schema_data: bytes,
        message_encoding: str,
        metadata: Mapping[str, str] | None = None,
    ) -> None:
        """Send one encoded message on the channel ``topic`` (``record=False``: live only)."""
        channel = {
            "schema_name": schema_name,
            "schema_encoding": schema_encoding,
            "schema_data": schema_data,
            "message_encoding": message_encoding,
            "metadata": metadata,
        }
        self._send(Message(topic, int(host_ns), data, channel, int(sequence), record))

    def _send(self, message: Message) -> None:
        """Where one message goes: the one thing a subclass says."""
        raise NotImplementedError

    def emit_foxglove(
        self,
        topic: str,
        meta: dict[str, str],
        host_ns: int,
        msg: Any,
        *,
        record: bool = True,
    ) -> None:
        """One ``foxglove.messages`` object, in Foxglove's protobuf schema."""
        schema = foxglove_schema(type(msg))
        self.emit(
            topic,
            int(host_ns),
            msg.encode(),
            record=record,
            schema_name=schema.name,
            schema_encoding=schema.encoding,
            schema_data=schema.data,
            message_encoding="protobuf",
            metadata=meta,
        )

    def emit_json(
        self,
        topic: str,
        schema_name: str,
        meta: Mapping[str, str] | None,
        host_ns: int,
        msg: Any,
        *,
        record: bool = True,
        schema: dict[str, Any] | None = None,
    ) -> None:
        """One JSON message (logs, status) in a JSON schema (by default, the
        one of that name the package knows)."""
        if schema is None:
            schema = FOXGLOVE_SCHEMAS.get(schema_name, {"type": "object"})
        self.emit(
            topic,
            int(host_ns),
            encode(msg),
            record=record,
            schema_name=schema_name,
            schema_encoding=SCHEMA_ENCODING,
            schema_data=schema_bytes(schema),
            message_encoding=MESSAGE_ENCODING,
            metadata=meta,
        )

    def emit_proto(
        self,
        topic: str,
        codec: StreamCodec,
        meta: dict[str, str],
        host_ns: int,
        fields: Mapping[str, Any],
        counter: int = 0,
        *,
        record: bool = True,
    ) -> None:
        """One message of a :class:`StreamCodec` type (``/jaw``, a device stream)."""
        self.emit(
            topic,
            int(host_ns),
            codec.encode(counter, fields),
            sequence=int(counter),
            record=record,
            schema_name=codec.schema_name,
            schema_encoding="protobuf",
            schema_data=codec.schema_data,
            message_encoding="protobuf",
            metadata=meta,
        )


class _Pace:
    """When a view is next due in the file, and live."""

    __slots__ = ("file_ns", "live_ns", "next_file", "next_live")

    def __init__(self, file_hz: float, live_hz: float | None) -> None:
        self.file_ns = int(1e9 / file_hz) if file_hz > 0 else None
        self.live_ns = int(1e9 / live_hz) if live_hz else 0
        self.next_file = 0
        self.next_live = 0

    def due(self, t: int, live: bool) -> tuple[bool, bool]:
        """(write it at all, write it to the file) at host time ``t``."""
        to_file = self.file_ns is not None and t >= self.next_file
        to_live = live and t >= self.next_live
        return to_file or to_live, to_file

    def done(self, t: int, to_file: bool) -> None:
        if to_file:
            self.next_file = t + self.file_ns  # type: ignore[operator]
        self.next_live = t + self.live_ns


class FoxgloveViews:
    """Foxglove messages from device samples, handed to an emitter.

    Each view has two paces: the file gets at most ``file_rate`` messages a
    second of a view (enough to review a session, a fraction of the bytes),
    a live view every one (the skeleton at ``skeleton_rate``, a tool pose
    per camera frame, the jaw per HX711 sample).

    Parameters
    ----------
    emitter : Emitter
        Where the messages go: the session writer, or a
        :class:`LivePublisher`.
    hand_model : HandModel
    skeleton_rate : float
        Most skeleton messages per second, live.
    file_rate : float, default=10.0
        Most messages per second of each view in the file (0: none).
    segment_offsets_mm, mounts, glove_origin_mm, wrist_tool : optional
        See :class:`~handtool.recording.SessionWriter`.
    jaw : JawCalibration, optional
        For ``/jaw`` from the HX711 counts.
    """

    def __init__(
        self,
        emitter: Any,
        *,
        hand_model: HandModel,
        skeleton_rate: float = 30.0,
        file_rate: float = 10.0,
        segment_offsets_mm: Mapping[str, Sequence[float]] | None = None,
        mounts: Any = None,
        glove_origin_mm: Sequence[float] | None = None,
        wrist_tool: str = "wrist",
        jaw: Any = None,
    ) -> None:
        self.emitter = emitter
        self.hand_model = hand_model
        self.skeleton_rate = skeleton_rate
        self.file_rate = file_rate
        skeleton_file = min(file_rate, skeleton_rate) if skeleton_rate > 0 else 0
        # a view's name, or (device, stream) for each tracker's poses
        self._pace: dict[str | tuple[str | None, str], _Pace] = {
            "skeleton": _Pace(skeleton_file, skeleton_rate or None),
            "bones": _Pace(min(file_rate, 0.2), 1.0),
            "imus": _Pace(min(file_rate, 1.0), 5.0),
            "jaw": _Pace(file_rate, None),
        }
        self._skeleton_args = {
            "segment_offsets_mm": segment_offsets_mm,
            "mounts": mounts,
        }
        self._origin_m = (
            None if glove_origin_mm is None else [v / 1000.0 for v in glove_origin_mm]
        )
        self.wrist_tool = wrist_tool
        self.jaw = jaw
        self._skeleton: GloveSkeleton | None = None
        self._tools: dict[tuple[str | None, str], list[str]] = {}
        self._jaw_codec: StreamCodec | None = None

    def on_sample(
        self,
        key: tuple[str | None, str],
        stream: str,
        host_ns: int,
        fields: Mapping[str, Any],
        counter: int = 0,
    ) -> None:
        """The views of one sample of ``stream`` (``key``: device, stream)."""
        if stream == "imu" and "quaternion" in fields:
            self._write_skeleton(host_ns, fields)
        elif stream == "polaris":
            self._write_polaris(key, host_ns, fields)
        elif stream == "hx711" and self.jaw is not None and "counts" in fields:
            self._write_jaw(host_ns, fields["counts"], counter)

    def _write_skeleton(self, host_ns: int, fields: Mapping[str, Any]) -> None:
        live = self.emitter.wants_live
        q = np.asarray(fields["quaternion"], dtype=np.float64)
        if q.shape != (self.hand_model.n_sensors, 4):
            return
        due, to_file = self._pace["imus"].due(host_ns, live)
        if due:
            self._pace["imus"].done(host_ns, to_file)
            self._write_imus(host_ns, fields, to_file)
        due, to_file = self._pace["skeleton"].due(host_ns, live)
        if not due:
            return
        if self._skeleton is None:
            self._skeleton = GloveSkeleton(self.hand_model, **self._skeleton_args)
        valid = fields.get("valid", np.ones(len(q), dtype=bool))
        msg = self._skeleton.message(
            host_ns, q, valid, origin_m=self._origin_m or (0.0, 0.0, 0.0)
        )
        if msg is None:
            return
        self._pace["skeleton"].done(host_ns, to_file)
        self.emitter.emit_foxglove(
            "/glove/tf", {"view": "skeleton"}, host_ns, msg, record=to_file
        )
        due, to_file = self._pace["bones"].due(host_ns, live)
        if due:
            self._pace["bones"].done(host_ns, to_file)
            self.emitter.emit_foxglove(
                "/glove/bones",
                {"view": "bones"},
                host_ns,
                self._skeleton.bones(host_ns),
                record=to_file,
            )

    def _write_imus(
        self, host_ns: int, fields: Mapping[str, Any], to_file: bool
    ) -> None:
        """Each IMU's validity and calibration levels (5 Hz live, 1 Hz file)."""
        names = self.hand_model.sensor_names
        valid = np.asarray(fields.get("valid", np.ones(len(names), bool)), bool)
        cal = fields.get("calibration")
        cal = None if cal is None else np.asarray(cal).tolist()
        sensors = [
            {
                "name": n,
                "valid": bool(valid[i]),
                **({} if cal is None else {"calibration": cal[i]}),
            }
            for i, n in enumerate(names)
        ]
        msg = {
            "timestamp": foxglove_time(host_ns),
            "valid": int(valid.sum()),
            "of": len(names),
            "invalid": [n for i, n in enumerate(names) if not valid[i]],
            "sensors": sensors,
        }
        self.emitter.emit_json(
            "/glove/imus",
            "handtool.imu_status",
            {"view": "imus"},
            host_ns,
            msg,
            record=to_file,
        )

    def _write_jaw(self, host_ns: int, counts: Any, counter: int) -> None:
        due, to_file = self._pace["jaw"].due(host_ns, self.emitter.wants_live)
        if not due:
            return
        self._pace["jaw"].done(host_ns, to_file)
        angle = float(np.asarray(self.jaw.apply(np.asarray([counts])))[0])
        if self._jaw_codec is None:
            self._jaw_codec = StreamCodec(
                "jaw", {"angle_deg": 0.0, "counts": np.int64(0)}
            )
        self.emitter.emit_proto(
            "/jaw",
            self._jaw_codec,
            {"view": "jaw", "unit": "deg"},
            host_ns,
            {"angle_deg": angle, "counts": int(counts)},
            counter,
            record=to_file,
        )

    def _write_polaris(
        self, key: tuple[str | None, str], host_ns: int, fields: Mapping[str, Any]
    ) -> None:
        tools = self._tools.get(key)
        if tools is None:
            tools = self._tools[key] = [
                t for t in polaris_tools(fields) if f"{t}/translation" in fields
            ]
        pace = self._pace.get(key)
        if pace is None:
            pace = self._pace[key] = _Pace(self.file_rate, None)
        due, to_file = pace.due(host_ns, self.emitter.wants_live)
        if not due and self._origin_m is not None:
            return
        pace.done(host_ns, to_file)
        poses = polaris_messages(host_ns, fields, tools)
        if self._origin_m is None and self.wrist_tool in poses:
            self._origin_m = [float(v) for v in poses[self.wrist_tool][1]]
        for tool, (msg, _) in poses.items():
            self.emitter.emit_foxglove(
                f"/polaris/{tool}/pose",
                {"view": "pose", "tool": tool},
                host_ns,
                msg,
                record=to_file,
            )


class LivePublisher(Emitter):
    """An emitter for :class:`FoxgloveViews` that publishes on a live view only.

    Samples are queued and turned into messages on a thread of its own, so
    the caller's loop (teleoperation) is not slowed by the encoding. At most
    ``max_backlog`` samples wait; more are dropped (and counted).

    Parameters
    ----------
    live : LiveView
        A started live view.
    max_backlog : int, default=256
    threaded : bool, default=True
        False: :meth:`sample` publishes at once, in the caller's thread
        (playback).
    static_pose : StaticPose, optional
        Sets ``mounts`` so that the skeleton is straight in the static pose.
    **views
        Passed to :class:`FoxgloveViews` (``hand_model`` is required).
    """

    def __init__(
        self,
        live: Any,
        *,
        max_backlog: int = 256,
        threaded: bool = True,
        static_pose: Any = None,
        **views: Any,
    ) -> None:
        if static_pose is not None and views.get("mounts") is None:
            views["mounts"] = mounts_from_static_pose(
                static_pose, views.get("hand_model")
            )
        self.live = live
        self.views = FoxgloveViews(self, **views)
        self.max_backlog = int(max_backlog)
        self.dropped = 0
        self._queue: queue.Queue[Any] = queue.Queue()
        self._codecs: dict[str, StreamCodec] = {}
        self._thread: threading.Thread | None = None
        if threaded:
            self._thread = threading.Thread(
                target=self._loop, name="handtool-live-views", daemon=True
            )
            self._thread.start()

    # ---------------------------------------------------------- the emitter
    def _send(self, message: Message) -> None:
        self.live.publish(
            message.topic, message.data, message.host_ns, **message.channel
        )

    def publish_json(
        self, topic: str, schema: dict[str, Any], host_ns: int, msg: Any
    ) -> None:
        """Publish one JSON message in a JSON schema of your own (``title``: its name)."""
        name = str(schema.get("title", topic))
        self.emit_json(topic, name, None, host_ns, msg, schema=schema)

    # ------------------------------------------------------------- samples
    def sample(
        self, device: str | None, stream: str, host_ns: int, counter: int, fields: Any
    ) -> None:
        """Queue one device sample: its stream channel and its views."""
        if self._thread is None:
            self._publish(device, stream, int(host_ns), int(counter), fields)
            return
        if self._queue.qsize() >= self.max_backlog:
            self.dropped += 1
            return
        self._queue.put((device, stream, int(host_ns), int(counter), fields))

    def frame(self, device: str | None, frame: Any) -> None:
        """Queue every sample of a device frame (``frame.stream_records()``)."""
        for stream, (counter, fields) in frame.stream_records().items():
            self.sample(device, stream, frame.host_ns, counter, fields)

    def _loop(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            self._publish(*item)

    def _publish(
        self, device: str | None, stream: str, host_ns: int, counter: int, fields: Any
    ) -> None:
        try:
            codec = self._codecs.get(stream)
            if codec is None:
                codec = self._codecs[stream] = StreamCodec(stream, fields)
            self.emit_proto(
                f"/{stream}",
                codec,
                {"stream": stream, "device": device or ""},
                host_ns,
                fields,
                counter,
            )
            self.views.on_sample((device, stream), stream, host_ns, fields, counter)
        except Exception:  # a live view must never stop teleoperation
            self.live.errors += 1

    def close(self) -> None:
        """Publish what is queued, then stop the thread."""
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join(timeout=5.0)
