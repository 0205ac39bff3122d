"""Reading session files back, finished or not."""

from __future__ import annotations

import base64
import io
import json
import struct
import zlib
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Metadata, Schema, Statistics

from ..devices import CorruptRecord
from ..exceptions import RecordingError
from ..hand import HandModel
from ..timeseries import Stream

__all__ = ["Recording", "RecoveryReport", "read_session"]

_MAGIC = bytes([137, 77, 67, 65, 80, 48, 13, 10])
_HEAD = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")


@dataclass
class RecoveryReport:
    """What :func:`read_session` found in a file, and what it could not read.

    Attributes
    ----------
    path : str
    complete : bool
        The file ends with a footer and the closing magic: it was closed
        properly. An unfinished file (the recorder was killed, the disk
        filled) is ``False`` but still read up to its last whole record.
    has_summary : bool
        The summary section (statistics, indexes) was present.
    messages : int
        Messages recovered, all channels.
    messages_by_topic : dict of str to int
    expected_messages : int or None
        The count the summary's statistics promise, when there is one.
    chunks, bad_chunks : int
        Chunks read, and chunks skipped because their CRC or compression was
        broken (their messages are lost; the count says so).
    file_bytes, read_bytes : int
        Size of the file, and the offset up to which it parsed.
    first_ns, last_ns : int or None
        Log time of the first and last message recovered.
    problems : list of str
        Everything that was wrong, in words.
    """

    path: str
    complete: bool = False
    has_summary: bool = False
    messages: int = 0
    messages_by_topic: dict[str, int] = field(default_factory=dict)
    expected_messages: int | None = None
    chunks: int = 0
    bad_chunks: int = 0
    file_bytes: int = 0
    read_bytes: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    problems: list[str] = field(default_factory=list)

    @property
    def lost_bytes(self) -> int:
        """Bytes at the end of the file that did not form a whole record."""
        return self.file_bytes - self.read_bytes

    @property
    def duration_s(self) -> float:
        """Seconds between the first and last message recovered."""
        if self.first_ns is None or self.last_ns is None:
            return 0.0
        return (self.last_ns - self.first_ns) / 1e9

    def __str__(self) -> str:
        state = "complete" if self.complete else "UNFINISHED (no footer)"
        text = (
            f"{self.path}: {state}; recovered {self.messages:,} messages over "
            f"{self.duration_s:.1f} s in {self.chunks} chunks"
        )
        if self.expected_messages is not None:
            text += f" (summary expects {self.expected_messages:,})"
        if self.lost_bytes:
            text += f"; {self.lost_bytes:,} trailing bytes were an incomplete record"
        if self.bad_chunks:
            text += f"; {self.bad_chunks} corrupt chunks skipped"
        return text + "."


@dataclass
class Recording:
    """A session file read back: streams, metadata, attachments, logs.

    Attributes
    ----------
    path : Path
    streams : dict of str to Stream
        Every device stream, keyed by stream name (``"imu"``, ``"hx711"``,
        ``"polaris"``), or ``"<device>/<stream>"`` when two devices recorded
        a stream of the same name. ``host_ns`` is the host receipt time,
        ``counter`` the device's counter, fields keep their dtype and units;
        ``meta`` holds the device name and its info.
    metadata : dict of str to dict of str to str
        The MCAP metadata records, by name.
    attachments : dict of str to bytes
    corrupt : dict of str to list of CorruptRecord
        Each device's log of rejected input.
    report : RecoveryReport
    logs : dict of str to list of (int, int, str)
        Each device's events (errors, reconnections) as
        ``(host_ns, level, message)``, levels as in ``foxglove.Log``.
    """

    path: Path
    streams: dict[str, Stream]
    metadata: dict[str, dict[str, str]]
    attachments: dict[str, bytes]
    corrupt: dict[str, list[CorruptRecord]]
    report: RecoveryReport
    logs: dict[str, list[tuple[int, int, str]]] = field(default_factory=dict)

    @property
    def session(self) -> dict[str, str]:
        """The ``handtool.session`` metadata (start time, notes, versions)."""
        return dict(self.metadata.get("handtool.session", {}))

    @property
    def notes(self) -> str:
        """The operator's notes."""
        return self.session.get("notes", "")

    @property
    def devices(self) -> dict[str, dict[str, Any]]:
        """Device info by device name: plugin, url, firmware, config, stats."""
        out = _device_records(self.metadata)
        end = self.metadata.get("handtool.session_end", {})
        stats = _maybe_json(end.get("device_stats", "{}"))
        for dev, s in (stats or {}).items():
            out.setdefault(dev, {})["stats"] = s
        return out

    @property
    def hand_model(self) -> HandModel | None:
        """The hand model the session was recorded with, if stored."""
        raw = self.attachments.get("hand_model.json")
        if raw is None:
            return None
        return HandModel.from_dict(json.loads(raw))

    def calibration(self, name: str) -> Any:
        """A calibration stored with the session (plain data from its JSON).

        Raises
        ------
        KeyError
            If the session holds no calibration of that name.
        """
        raw = self.attachments.get(f"calibration/{name}.json")
        if raw is None:
            known = sorted(
                a.removeprefix("calibration/").removesuffix(".json")
                for a in self.attachments
                if a.startswith("calibration/")
            )
            raise KeyError(
                f"no calibration {name!r} in {str(self.path)!r}; it holds {known!r}."
            )
        return json.loads(raw)

    def __repr__(self) -> str:
        streams = {k: len(v) for k, v in self.streams.items()}
        done = self.report.complete
        return f"Recording({str(self.path)!r}, streams={streams!r}, complete={done})"


def _device_records(metadata: dict[str, dict[str, str]]) -> dict[str, dict[str, Any]]:
    """``handtool.device.<name>`` records by device name, JSON values decoded."""
    return {
        name.removeprefix("handtool.device."): {
            k: _maybe_json(v) for k, v in data.items()
        }
        for name, data in metadata.items()
        if name.startswith("handtool.device.")
    }


def _maybe_json(value: str) -> Any:
    try:
        return json.loads(value)
    except (TypeError, ValueError):
        return value


class _StreamBuilder:
    def __init__(self, channel: Channel) -> None:
        meta = dict(channel.metadata)
        self.stream = meta.get("stream", "")
        self.device = meta.get("device", "")
        self.topic = channel.topic
        self.fields: dict[str, dict[str, Any]] = json.loads(meta.get("fields", "{}"))
        self.meta: dict[str, Any] = _maybe_json(meta.get("meta", "{}")) or {}
        self.host: list[int] = []
        self.counter: list[int] = []
        self.values: dict[str, list[Any]] = {k: [] for k in self.fields}

    def add(self, data: bytes) -> None:
        msg = json.loads(data)
        self.host.append(msg["host_ns"])
        self.counter.append(msg["counter"])
        for key, values in self.values.items():
            values.append(msg.get(key))

    def build(self, name: str, device_info: dict[str, Any]) -> Stream:
        fields = {}
        for key, values in self.values.items():
            info = self.fields[key]
            dtype = np.dtype(info["dtype"]) if info["dtype"] != "|O" else object
            shape = tuple(info["shape"])
            if not values:
                fields[key] = np.empty((0, *shape), dtype=dtype)
                continue
            try:
                fields[key] = np.array(values, dtype=dtype)
            except (TypeError, ValueError) as err:
                raise RecordingError(
                    f"field {key!r} of stream {name!r} does not have one shape "
                    f"and type in every message ({err}); the file is damaged."
                ) from err
        units = {k: v.get("unit", "") for k, v in self.fields.items()}
        meta = {
            **(self.meta if isinstance(self.meta, dict) else {}),
            "device": self.device,
            "topic": self.topic,
            "device_info": device_info,
        }
        return Stream(
            name=self.stream,
            host_ns=np.array(self.host, dtype=np.int64),
            counter=np.array(self.counter, dtype=np.int64),
            fields=fields,
            units=units,
            meta=meta,
        )


def _decompress(chunk: Chunk) -> bytes:
    if chunk.compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(
            chunk.data, max_output_size=chunk.uncompressed_size
        )
    if chunk.compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(chunk.data)
    if chunk.compression == "":
        return bytes(chunk.data)
    raise ValueError(f"unknown compression {chunk.compression!r}")


def read_session(path: str | Path, *, strict: bool = False) -> Recording:
    """Read a session file into streams, metadata and logs.

    An unfinished file (the recorder was killed, the machine lost power, the
    disk filled) is read up to its last whole record; ``report`` says how
    much was recovered and what was missing.

    Parameters
    ----------
    path : str or Path
        A ``.mcap`` file written by :class:`~handtool.recording.Recorder` or
        :func:`~handtool.recording.write_session`.
    strict : bool, default=False
        Raise :class:`RecordingError` instead of recovering from an
        unfinished or damaged file.

    Returns
    -------
    recording : Recording

    Raises
    ------
    RecordingError
        The file does not exist, is not an MCAP file, or (``strict``) is not
        complete.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from handtool.recording import write_session
    >>> s = Stream(name="polaris", host_ns=[0, 16_666_667], counter=[10, 11],
    ...            fields={"tool/quaternion": [[1.0, 0, 0, 0], [np.nan] * 4],
    ...                    "tool/translation": [[0.0, 0, -1500], [np.nan] * 3]})
    >>> with tempfile.TemporaryDirectory() as d:
    ...     rec = read_session(write_session(pathlib.Path(d) / "s.mcap", [s]))
    >>> p = rec.streams["polaris"]
    >>> p.counter.tolist(), p["tool/translation"][1].tolist()
    ([10, 11], [nan, nan, nan])
    >>> p.units["tool/translation"]
    'mm'
    """
    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"no recording at {str(path)!r}; check the path.")
    report = RecoveryReport(path=str(path), file_bytes=path.stat().st_size)
    channels: dict[int, Channel] = {}
    builders: dict[int, _StreamBuilder] = {}
    corrupt_channels: dict[int, str] = {}
    corrupt: dict[str, list[CorruptRecord]] = defaultdict(list)
    log_channels: dict[int, str] = {}
    logs: dict[str, list[tuple[int, int, str]]] = defaultdict(list)
    by_channel: dict[int, int] = defaultdict(int)
    metadata: dict[str, dict[str, str]] = {}
    attachments: dict[str, bytes] = {}
    state: dict[str, Any] = {"first": None, "last": None, "orphans": 0, "damaged": 0}

    def on_channel(ch: Channel) -> None:
        if ch.id in channels:
            return
        channels[ch.id] = ch
        meta = dict(ch.metadata)
        if meta.get("stream"):
            builders[ch.id] = _StreamBuilder(ch)
        elif meta.get("view") == "corrupt":
            corrupt_channels[ch.id] = meta.get(
                "device", ch.topic.strip("/").split("/")[0]
            )
        elif meta.get("view") == "log":
            log_channels[ch.id] = meta.get("device", ch.topic.strip("/").split("/")[0])

    def on_message(channel_id: int, log_time: int, data: bytes) -> None:
        if channel_id not in channels:
            state["orphans"] += 1
            return
        by_channel[channel_id] += 1
        if state["first"] is None or log_time < state["first"]:
            state["first"] = log_time
        if state["last"] is None or log_time > state["last"]:
            state["last"] = log_time
        b = builders.get(channel_id)
        if b is not None:
            try:
                b.add(data)
            except (ValueError, KeyError, TypeError):
                state["damaged"] += 1
                by_channel[channel_id] -= 1
        elif channel_id in corrupt_channels:
            msg = json.loads(data)
            corrupt[corrupt_channels[channel_id]].append(
                CorruptRecord(
                    int(msg.get("host_ns", log_time)),
                    base64.b64decode(msg.get("raw_b64", "")),
                    str(msg.get("reason", msg.get("message", ""))),
                )
            )
        elif channel_id in log_channels:
            msg = json.loads(data)
            logs[log_channels[channel_id]].append(
                (
                    int(msg.get("host_ns", log_time)),
                    int(msg.get("level", 0)),
                    str(msg.get("message", "")),
                )
            )

    def parse_chunk_records(data: bytes) -> None:
        view = memoryview(data)
        pos, end = 0, len(data)
        while pos + 9 <= end:
            opcode, length = _HEAD.unpack_from(view, pos)
            body = pos + 9
            if body + length > end:
                raise ValueError("record runs past the end of its chunk")
            if opcode == Opcode.MESSAGE:
                cid, _seq, log_time, _pub = _MSG.unpack_from(view, body)
                on_message(cid, log_time, bytes(view[body + 22 : body + length]))
            elif opcode == Opcode.CHANNEL:
                on_channel(
                    Channel.read(ReadDataStream(io.BytesIO(view[body : body + length])))
                )
            pos = body + length

    with open(path, "rb") as f:
        if f.read(8) != _MAGIC:
            raise RecordingError(
                f"{str(path)!r} is not an MCAP file (bad magic); is it a recording?"
            )
        pos = 8
        footer = False
        size = report.file_bytes
        while True:
            head = f.read(9)
            if len(head) == 0:
                break
            if len(head) < 9:
                report.problems.append(
                    f"the file ends inside a record header at byte {pos}"
                )
                break
            opcode, length = _HEAD.unpack(head)
            if pos + 9 + length > size:
                report.problems.append(
                    f"the last record (opcode {opcode:#04x}) at byte {pos} is cut off: "
                    f"{size - pos - 9} of {length} bytes present"
                )
                break
            body = f.read(length)
            stream = ReadDataStream(io.BytesIO(body))
            try:
                if opcode == Opcode.CHUNK:
                    report.chunks += 1
                    try:
                        chunk = Chunk.read(stream)
                        data = _decompress(chunk)
                        if (
                            chunk.uncompressed_crc
                            and zlib.crc32(data) != chunk.uncompressed_crc
                        ):
                            raise ValueError("CRC mismatch")
                        parse_chunk_records(data)
                    except Exception as err:  # a broken chunk must not stop the rest
                        report.bad_chunks += 1
                        report.problems.append(
                            f"chunk at byte {pos} is damaged ({err}); skipped"
                        )
                elif opcode == Opcode.CHANNEL:
                    on_channel(Channel.read(stream))
                elif opcode == Opcode.MESSAGE:
                    cid, _seq, log_time, _pub = _MSG.unpack_from(body, 0)
                    on_message(cid, log_time, body[22:])
                elif opcode == Opcode.SCHEMA:
                    Schema.read(stream)
                elif opcode == Opcode.METADATA:
                    m = Metadata.read(stream)
                    metadata[m.name] = dict(m.metadata)
                elif opcode == Opcode.ATTACHMENT:
                    a = Attachment.read(stream)
                    attachments[a.name] = bytes(a.data)
                elif opcode == Opcode.DATA_END:
                    report.has_summary = True  # the summary follows; checked below
                elif opcode == Opcode.STATISTICS:
                    report.expected_messages = Statistics.read(stream).message_count
                elif opcode == Opcode.FOOTER:
                    footer = True
            except Exception as err:  # a damaged record is skipped, not fatal
                report.problems.append(
                    f"record (opcode {opcode:#04x}) at byte {pos} is damaged ({err!r}); "
                    "skipped"
                )
            pos += 9 + length
            report.read_bytes = pos
            if footer:
                report.complete = f.read(8) == _MAGIC
                if report.complete:
                    report.read_bytes += 8
                else:
                    report.problems.append(
                        "the footer is not followed by the closing magic"
                    )
                break
    if not footer:
        report.problems.append(
            "no footer: the recording was not closed (killed, crashed or still running)"
        )
    if state["damaged"]:
        report.problems.append(f"{state['damaged']} messages did not decode; skipped")
    if state["orphans"]:
        report.problems.append(
            f"{state['orphans']} messages name a channel the file never declares"
        )
    report.has_summary = report.has_summary and report.expected_messages is not None
    report.messages = sum(by_channel.values())
    report.messages_by_topic = {
        channels[c].topic: n for c, n in sorted(by_channel.items())
    }
    report.first_ns, report.last_ns = state["first"], state["last"]
    if (
        report.expected_messages is not None
        and report.expected_messages != report.messages
    ):
        report.problems.append(
            f"the summary counts {report.expected_messages} messages but "
            f"{report.messages} were read"
        )
    if strict and (not report.complete or report.bad_chunks):
        raise RecordingError(f"{report}; problems: {report.problems}")
    devices = _device_records(metadata)
    names: dict[str, int] = defaultdict(int)
    for b in builders.values():
        names[b.stream] += 1
    streams: dict[str, Stream] = {}
    for b in builders.values():
        key = (
            b.stream
            if names[b.stream] == 1
            else f"{b.device or b.topic.strip('/')}/{b.stream}"
        )
        streams[key] = b.build(key, devices.get(b.device, {}))
    return Recording(
        path=path,
        streams=streams,
        metadata=metadata,
        attachments=attachments,
        corrupt=dict(corrupt),
        report=report,
        logs=dict(logs),
    )
