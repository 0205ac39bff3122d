"""Writing session files: MCAP with protobuf channels, flushed twice a second."""

from __future__ import annotations

import base64
import contextlib
import errno
import os
import shutil
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO, Any

from mcap.writer import CompressionType, IndexType, Writer

from .._checks import check_number
from ..exceptions import RecordingError
from ..hand import HandModel
from ._codec import encode, foxglove_time, to_json_text
from ._proto import StreamCodec
from ._schemas import LIBRARY, PROFILE, describe_field, unit_of
from ._views import Emitter, FoxgloveViews, Message

__all__ = ["SessionWriter"]

_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}
#: The MCAP indexes a session file has: all but the per-message ones.
INDEX_TYPES = IndexType.ALL & ~IndexType.MESSAGE
#: Free space below which :meth:`SessionWriter.open` refuses to start.
DEFAULT_MIN_FREE_BYTES = 200 * 1024 * 1024


class SessionWriter(Emitter):
    """Low-level writer of one session file.

    Not thread-safe: :class:`~handtool.recording.Recorder` feeds it from a
    single writer thread. Use it directly to convert streams you already have
    (see :func:`write_session`).

    Parameters
    ----------
    path : str or Path
        The ``.mcap`` file to create.
    overwrite : bool, default=False
        Replace an existing file; otherwise an existing file is an error.
    flush_interval : float, default=0.5
        Seconds between flushes to the operating system (each flush closes an
        MCAP chunk). After a crash at most this much, plus what was queued,
        is lost.
    fsync : bool, default=True
        Also ``fsync`` at each flush, so a power cut loses no more than a
        process kill.
    compression : {"zstd", "lz4", "none"}, default="zstd"
    chunk_size : int, default=262144
        Bytes after which a chunk is closed even between flushes.
    min_free_bytes : int, default=200 MiB
        :meth:`open` fails with :class:`RecordingError` when the file system
        has less free space than this.
    foxglove : bool, default=True
        Compute the Foxglove views (skeleton, tool poses, jaw): for a live
        view, and for the file at ``view_rate``.
    hand_model : HandModel, optional
        For the glove skeleton; the default model when omitted.
    skeleton_rate : float, default=30.0
        Most skeleton messages per second on a live view (the IMU stream is
        faster).
    view_rate : float, default=0.0
        Most messages per second of each Foxglove view in the file (the
        skeleton, each tool's pose, the jaw); 0: none. The views are the
        device streams seen another way, so by default only a live view
        gets them (at full rate), and ``handtool view FILE`` computes them
        anew from the streams; 10 lets Foxglove show the hand when it opens
        the file itself, for about 30 MB more per hour.
    segment_offsets_mm, mounts : optional
        See :class:`~handtool.recording._foxglove.GloveSkeleton`.
    glove_origin_mm : sequence of 3 floats, optional
        Where the glove's IMU world frame sits in the Polaris camera frame;
        by default at the first position reported for ``wrist_tool``.
    wrist_tool : str, default="wrist"
    float_precision : {"float64", "float32"}, default="float64"
        How ``float64`` sample fields are stored: exactly, or as 32-bit
        floats (half the size; the :class:`~handtool.recording.Recorder`'s
        default, since no device here resolves finer than float32).
    jaw : JawCalibration, optional
        With it, every HX711 sample also gives a ``/jaw`` message (the jaw
        angle in degrees).
    live : LiveView, optional
        A started :class:`~handtool.recording.LiveView`: every message
        written is also published on it.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> with tempfile.TemporaryDirectory() as d:
    ...     w = SessionWriter(pathlib.Path(d) / "s.mcap").open()
    ...     w.write_sample("hx711", 1_000, 0, {"counts": 12})
    ...     w.close()
    ...     w.message_count
    1
    """

    def __init__(
        self,
        path: str | Path,
        *,
        overwrite: bool = False,
        flush_interval: float = 0.5,
        fsync: bool = True,
        compression: str = "zstd",
        chunk_size: int = 256 * 1024,
        min_free_bytes: int = DEFAULT_MIN_FREE_BYTES,
        foxglove: bool = True,
        hand_model: HandModel | None = None,
        skeleton_rate: float = 30.0,
        view_rate: float = 0.0,
        segment_offsets_mm: Mapping[str, Sequence[float]] | None = None,
        mounts: Any = None,
        glove_origin_mm: Sequence[float] | None = None,
        wrist_tool: str = "wrist",
        float_precision: str = "float64",
        jaw: Any = None,
        live: Any = None,
    ) -> None:
        if float_precision not in ("float64", "float32"):
            raise ValueError(
                f"float_precision={float_precision!r}: use 'float64' (exact) or "
                "'float32' (half the size)."
            )
        self.float_precision = float_precision
        if compression not in _COMPRESSION:
            raise ValueError(
                f"compression={compression!r} is not supported; use one of "
                f"{sorted(_COMPRESSION)!r}."
            )
        check_number("flush_interval", flush_interval)
        self.path = Path(path)
        self.overwrite = overwrite
        self.flush_interval = float(flush_interval)
        self.fsync = fsync
        self.compression = compression
        self.chunk_size = int(chunk_size)
        self.min_free_bytes = int(min_free_bytes)
        self.foxglove = foxglove
        if hand_model is None:
            from ..hand import default_hand_model

            hand_model = default_hand_model()
        self.hand_model = hand_model
        self.jaw = jaw
        self.live = live
        self._views = (
            FoxgloveViews(
                self,
                hand_model=hand_model,
                skeleton_rate=skeleton_rate,
                file_rate=view_rate,
                segment_offsets_mm=segment_offsets_mm,
                mounts=mounts,
                glove_origin_mm=glove_origin_mm,
                wrist_tool=wrist_tool,
                jaw=jaw,
            )
            if foxglove
            else None
        )
        self._file: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._schemas: dict[tuple[str, str, bytes], int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        # channel id -> what the live view needs to advertise it
        self._live_channels: dict[int, tuple[str, dict[str, Any]]] = {}
        self._codecs: dict[tuple[str | None, str], StreamCodec] = {}
        self._topics: set[str] = set()
        self._stream_channel: dict[tuple[str | None, str], int] = {}
        self._next_flush = 0.0
        self.message_count = 0
        self.bytes_written = 0

    # ------------------------------------------------------------ lifecycle
    @property
    def is_open(self) -> bool:
        """Whether :meth:`open` succeeded and :meth:`close` was not called."""
        return self._writer is not None

    def open(self) -> SessionWriter:
        """Create the file and write its header; fail now, not in an hour.

        Raises
        ------
        RecordingError
            The folder does not exist, the path exists (and ``overwrite`` is
            false) or is a folder, the file cannot be created or written
            (permissions, read-only or full disk), or free space is below
            ``min_free_bytes``.
        """
        path = self.path
        parent = path.parent if str(path.parent) else Path(".")
        if path.is_dir():
            raise RecordingError(
                f"path={str(path)!r} is a folder; give a file name such as "
                "'session.mcap'."
            )
        if not parent.is_dir():
            raise RecordingError(
                f"cannot record to {str(path)!r}: the folder {str(parent)!r} does not "
                "exist; create it first or choose another path."
            )
        is_device = path.exists() and not path.is_file()
        if path.exists() and not self.overwrite and not is_device:
            raise RecordingError(
                f"{str(path)!r} already exists; choose a new file name or pass "
                "overwrite=True to replace it."
            )
        if not is_device:
            free = shutil.disk_usage(parent).free
            if free < self.min_free_bytes:
                raise RecordingError(
                    f"only {free / 2**20:.1f} MiB free on the file system of "
                    f"{str(parent)!r}, below the {self.min_free_bytes / 2**20:.0f} "
                    "MiB a recording keeps free to start; free some space or "
                    "record to another disk."
                )
        try:
            self._file = open(path, "wb")  # noqa: SIM115 - kept open for the session
            self._writer = Writer(
                self._file,
                chunk_size=self.chunk_size,
                compression=_COMPRESSION[self.compression],
                # The chunk index finds every chunk; per-message indexes (16
                # bytes a message, outside the compression) only speed up
                # topic filtering of chunks this small.
                index_types=INDEX_TYPES,
            )
            self._writer.start(profile=PROFILE, library=LIBRARY)
            self._file.flush()
            if self.fsync and not is_device:
                os.fsync(self._file.fileno())
        except OSError as err:
            self.discard()  # a header-less file would only block the retry
            raise RecordingError(self._os_message(err)) from err
        self._next_flush = time.monotonic() + self.flush_interval
        return self

    def discard(self) -> None:
        """Close without a footer and delete the file: a session that never started.

        A device path (``/dev/null``, a FIFO) is closed, not deleted. Safe to
        call twice.
        """
        self._abort()
        if self.path.is_file():
            with contextlib.suppress(OSError):
                self.path.unlink()

    def _os_message(self, err: OSError) -> str:
        what = {
            errno.ENOSPC: "the disk is full",
            errno.EDQUOT: "the disk quota is exceeded",
            errno.EACCES: "permission denied",
            errno.EPERM: "permission denied",
            errno.EROFS: "the file system is read-only",
        }.get(err.errno or 0, err.strerror or str(err))
        return (
            f"cannot write the recording {str(self.path)!r}: {what} ({err}). "
            "Check free space and write permission, or choose another path."
        )

    def _abort(self) -> None:
        self._writer = None
        if self._file is not None:
            with contextlib.suppress(OSError):
                self._file.close()
            self._file = None

    def close(self) -> None:
        """Write the summary and footer and close the file. Safe to call twice."""
        if self._writer is None:
            return
        try:
            self._writer.finish()
            self._file.flush()  # type: ignore[union-attr]
            if self.fsync and self.path.is_file():
                os.fsync(self._file.fileno())  # type: ignore[union-attr]
            self.bytes_written = self._file.tell()  # type: ignore[union-attr]
        except OSError as err:
            self._abort()
            raise RecordingError(self._os_message(err)) from err
        self._abort()

    def __enter__(self) -> SessionWriter:
        return self if self.is_open else self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -------------------------------------------------------------- writing
    def _require(self) -> Writer:
        if self._writer is None:
            raise RecordingError(
                f"the recording {str(self.path)!r} is not open; call open() first."
            )
        return self._writer

    def _schema(self, name: str, encoding: str, data: bytes) -> int:
        key = (name, encoding, data)
        if key not in self._schemas:
            self._schemas[key] = self._require().register_schema(
                name=name, encoding=encoding, data=data
            )
        return self._schemas[key]

    def _channel(
        self,
        topic: str,
        *,
        schema_name: str,
        schema_encoding: str,
        schema_data: bytes,
        message_encoding: str,
        metadata: Mapping[str, str] | None = None,
    ) -> int:
        key = (topic, schema_name)
        if key not in self._channels:
            sid = self._schema(schema_name, schema_encoding, schema_data)
            meta = dict(metadata or {})
            cid = self._channels[key] = self._require().register_channel(
                topic=topic,
                message_encoding=message_encoding,
                schema_id=sid,
                metadata=meta,
            )
            self._topics.add(topic)
            self._live_channels[cid] = (
                topic,
                {
                    "schema_name": schema_name,
                    "schema_encoding": schema_encoding,
                    "schema_data": schema_data,
                    "message_encoding": message_encoding,
                    "metadata": meta,
                },
            )
        return self._channels[key]

    # The emitter of the Foxglove views (see Emitter); ``record=False``: to
    # the live view only.
    @property
    def wants_live(self) -> bool:
        """Whether a live view takes messages (views then run at full rate)."""
        return self.live is not None

    def _send(self, message: Message) -> None:
        # the channel ``topic`` is registered on first use
        self._write(
            self._channel(message.topic, **message.channel),
            message.host_ns,
            message.data,
            message.sequence,
            record=message.record,
        )

    def _write(
        self,
        channel: int,
        log_time: int,
        data: bytes,
        sequence: int = 0,
        *,
        record: bool = True,
    ) -> None:
        if not record:
            if self.live is not None:
                topic, info = self._live_channels[channel]
                self.live.publish(topic, data, log_time, **info)
            return
        try:
            self._require().add_message(
                channel_id=channel,
                log_time=log_time,
                publish_time=log_time,
                data=data,
                sequence=sequence & 0xFFFFFFFF,
            )
        except OSError as err:
            self._abort()
            raise RecordingError(self._os_message(err)) from err
        self.message_count += 1
        if self.live is not None:
            topic, info = self._live_channels[channel]
            self.live.publish(topic, data, log_time, **info)

    def _stream_topic(self, device: str | None, stream: str) -> str:
        topic = f"/{stream}"
        if topic in self._topics:
            topic = f"/{device or 'device'}/{stream}"
            n = 2
            while topic in self._topics:
                topic, n = f"/{device or 'device'}{n}/{stream}", n + 1
        return topic

    def write_sample(
        self,
        stream: str,
        host_ns: int,
        counter: int,
        fields: Mapping[str, Any],
        *,
        device: str | None = None,
        units: Mapping[str, str] | None = None,
        meta: Mapping[str, Any] | None = None,
    ) -> None:
        """Write one device sample (and its Foxglove views).

        Parameters
        ----------
        stream : str
            ``"imu"``, ``"hx711"``, ``"polaris"`` or any other stream name.
        host_ns : int
            Host ``time.monotonic_ns()`` at receipt; the message's log and
            publish time.
        counter : int
            The device's own counter; kept in the message (and, modulo
            2**32, as the MCAP sequence).
        fields : mapping of str to array-like
            The sample, as a frame's ``stream_records()`` gives it.
        device : str, optional
            Which device produced it (a channel per device and stream).
        units : mapping, optional
            Units of fields beyond :data:`~._schemas.DEFAULT_UNITS`.
        meta : mapping, optional
            The stream's metadata (nominal rate...), kept with its channel;
            only read at a stream's first sample.
        """
        key = (device, stream)
        channel = self._stream_channel.get(key)
        if channel is None:
            codec = self._codecs[key] = StreamCodec(
                stream, fields, float32=self.float_precision == "float32"
            )
            topic = self._stream_topic(device, stream)
            units = dict(units or {})
            info = {}
            for f, v in fields.items():
                info[f] = {
                    **describe_field(v),
                    "unit": units.get(f) or unit_of(stream, f),
                    "proto": codec.proto_names[f],
                }
            chan_meta = {
                "stream": stream,
                "device": device or "",
                "fields": encode(info).decode(),
                "meta": to_json_text(dict(meta or {})),
            }
            channel = self._channel(
                topic,
                schema_name=codec.schema_name,
                schema_encoding="protobuf",
                schema_data=codec.schema_data,
                message_encoding="protobuf",
                metadata=chan_meta,
            )
            self._stream_channel[key] = channel
        data = self._codecs[key].encode(counter, fields)
        self._write(channel, int(host_ns), data, int(counter))
        if self._views is not None:
            self._views.on_sample(key, stream, int(host_ns), fields, int(counter))

    def write_status(self, host_ns: int, status: Mapping[str, Any]) -> None:
        """Each device's statistics (rates, drops, corrupt input), as JSON."""
        msg = {"timestamp": foxglove_time(host_ns), **status}
        self.emit_json(
            "/stats", "handtool.status", {"view": "status"}, int(host_ns), msg
        )

    def write_log(
        self, device: str, host_ns: int, message: str, *, level: int = 2
    ) -> None:
        """Log an event of a device (errors, reconnections) as ``foxglove.Log``."""
        self._log(device, "log", host_ns, level, str(message))

    def write_corrupt(self, device: str, host_ns: int, raw: bytes, reason: str) -> None:
        """Log one piece of input a device rejected (``foxglove.Log``)."""
        raw = bytes(raw)
        self._log(
            device,
            "corrupt",
            host_ns,
            3,
            f"{reason}: {raw[:200]!r}",
            reason=str(reason),
            raw_b64=base64.b64encode(raw).decode(),
        )

    def _log(
        self, device: str, view: str, host_ns: int, level: int, text: str, **extra: str
    ) -> None:
        msg = {
            "timestamp": foxglove_time(host_ns),
            "level": int(level),
            "message": text,
            "name": device,
            "file": "",
            "line": 0,
            "host_ns": int(host_ns),
            **extra,
        }
        self.emit_json(
            f"/{device}/{view}",
            "foxglove.Log",
            {"device": device, "view": view},
            int(host_ns),
            msg,
        )

    def write_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """Write an MCAP metadata record; non-string values become JSON."""
        flat = {
            str(k): v if isinstance(v, str) else to_json_text(v)
            for k, v in data.items()
        }
        try:
            self._require().add_metadata(name, flat)
        except OSError as err:
            self._abort()
            raise RecordingError(self._os_message(err)) from err

    def write_attachment(
        self, name: str, data: bytes | str, media_type: str = "application/json"
    ) -> None:
        """Write an MCAP attachment (a file inside the recording)."""
        raw = data.encode() if isinstance(data, str) else bytes(data)
        now = time.time_ns()
        try:
            self._require().add_attachment(
                create_time=now,
                log_time=time.monotonic_ns(),
                name=name,
                media_type=media_type,
                data=raw,
            )
        except OSError as err:
            self._abort()
            raise RecordingError(self._os_message(err)) from err

    # ------------------------------------------------------------- flushing
    def flush(self) -> None:
        """Close the open chunk and push everything to the operating system."""
        writer = self._require()
        try:
            writer.flush()
            if self.fsync and self.path.is_file():
                os.fsync(self._file.fileno())  # type: ignore[union-attr]
            self.bytes_written = self._file.tell()  # type: ignore[union-attr]
        except OSError as err:
            self._abort()
            raise RecordingError(self._os_message(err)) from err
        self._next_flush = time.monotonic() + self.flush_interval

    def maybe_flush(self) -> bool:
        """Flush if ``flush_interval`` has passed since the last flush."""
        if time.monotonic() >= self._next_flush:
            self.flush()
            return True
        return False
