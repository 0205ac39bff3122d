"""Reading session files back, finished or not."""

from __future__ import annotations

import base64
import json
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.records import Channel, Schema

from ..devices import CorruptRecord
from ..exceptions import RecordingError
from ..hand import HandModel
from ..timeseries import Stream
from ._proto import message_class
from ._scan import RecoveryReport, scan_records

__all__ = ["Recording", "RecoveryReport", "read_session", "sample_decoder"]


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
    def __init__(self, channel: Channel, schema: Schema | None) -> None:
        meta = dict(channel.metadata)
        self.stream = meta.get("stream", "")
        self.device = meta.get("device", "")
        self.topic = channel.topic
        self.fields: dict[str, dict[str, Any]] = json.loads(meta.get("fields", "{}"))
        self.meta: dict[str, Any] = _maybe_json(meta.get("meta", "{}")) or {}
        self.host: list[int] = []
        self.counter: list[int] = []
        self.values: dict[str, list[Any]] = {k: [] for k in self.fields}
        self._proto: Any = None
        if channel.message_encoding == "protobuf":
            if schema is None or schema.encoding != "protobuf":
                raise ValueError(f"channel {channel.topic!r} has no protobuf schema")
            self._proto = message_class(schema.name, schema.data)
            # (field, protobuf name, values per sample or None for a scalar, json)
            self._plan = []
            for key, info in self.fields.items():
                shape = info["shape"]
                size = int(np.prod(shape)) if shape else None
                self._plan.append(
                    (key, info.get("proto", key), size, info["dtype"] == "|O")
                )
            self.add = self._add_proto  # type: ignore[method-assign]

    def _add_proto(self, data: bytes, log_time: int) -> None:
        msg = self._proto.FromString(data)
        row = []
        for key, name, size, is_json in self._plan:
            value = getattr(msg, name)
            if is_json:
                value = json.loads(value) if value else None
            elif size is not None:
                value = list(value)
                if len(value) != size:
                    raise ValueError(f"{key!r} has {len(value)} values, not {size}")
            row.append(value)
        self.host.append(log_time)
        self.counter.append(msg.counter)
        for (key, *_), value in zip(self._plan, row, strict=True):
            self.values[key].append(value)

    def decode(self, data: bytes) -> tuple[int, dict[str, np.ndarray]]:
        """One message as ``(counter, fields)``, each field in its dtype and shape."""
        if self._proto is not None:
            msg = self._proto.FromString(data)
            counter = msg.counter
            values = {}
            for key, name, _size, is_json in self._plan:
                value = getattr(msg, name)
                values[key] = json.loads(value) if is_json else value
        else:
            raw = json.loads(data)
            counter, values = raw["counter"], {k: raw.get(k) for k in self.fields}
        out = {}
        for key, value in values.items():
            info = self.fields[key]
            dtype = np.dtype(info["dtype"]) if info["dtype"] != "|O" else object
            out[key] = np.array(value, dtype=dtype).reshape(info["shape"])
        return int(counter), out

    def add(self, data: bytes, log_time: int) -> None:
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
                fields[key] = np.array(values, dtype=dtype).reshape(len(values), *shape)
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


def sample_decoder(channel: Channel, schema: Schema | None) -> Any:
    """For a stream channel: ``decode(data) -> (counter, fields)``, else None."""
    if not dict(channel.metadata).get("stream"):
        return None
    try:
        return _StreamBuilder(channel, schema).decode
    except Exception:  # a channel that cannot be decoded is only not shown
        return None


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
    schemas: dict[int, Schema] = {}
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
            try:
                builders[ch.id] = _StreamBuilder(ch, schemas.get(ch.schema_id))
            except Exception as err:  # a damaged schema loses its channel only
                report.problems.append(
                    f"channel {ch.topic!r} cannot be decoded ({err}); its messages "
                    "are skipped"
                )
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
                b.add(data, log_time)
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

    for kind, rec in scan_records(path, report):
        if kind == "message":
            on_message(rec.channel_id, rec.log_time, rec.data)
        elif kind == "channel":
            on_channel(rec)
        elif kind == "schema":
            schemas.setdefault(rec.id, rec)
        elif kind == "metadata":
            metadata[rec.name] = dict(rec.metadata)
        elif kind == "attachment":
            attachments[rec.name] = bytes(rec.data)
    if state["damaged"]:
        report.problems.append(f"{state['damaged']} messages did not decode; skipped")
    if state["orphans"]:
        report.problems.append(
            f"{state['orphans']} messages name a channel the file never declares"
        )
    report.messages = sum(by_channel.values())
    report.messages_by_topic = {
        channels[c].topic: n for c, n in sorted(by_channel.items())
    }
    report.first_ns, report.last_ns = state["first"], state["last"]
    if report.expected_messages is not None:  # a finished file knows its count
        report.lost_messages = max(
            report.lost_messages, report.expected_messages - report.messages
        )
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
