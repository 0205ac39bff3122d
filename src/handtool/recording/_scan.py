"""Reading the records of an MCAP file that may be unfinished or damaged.

:func:`scan_records` walks a file record by record, opens every chunk it
can, and yields what it finds; what it cannot read goes into a
:class:`RecoveryReport` instead of an exception. :func:`read_session` and
:func:`recover_recording` are built on it.
"""

from __future__ import annotations

import io
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    MessageIndex,
    Metadata,
    Schema,
    Statistics,
)

from ..exceptions import RecordingError

__all__ = ["RawMessage", "RecoveryReport", "scan_records"]

_MAGIC = bytes([137, 77, 67, 65, 80, 48, 13, 10])
_HEAD = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")
_CHUNK_TIMES = struct.Struct("<QQ")


class RawMessage(NamedTuple):
    """One MCAP message record as stored: its channel id, times and bytes."""

    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes


@dataclass
class RecoveryReport:
    """What was found in a file, and what could not be read.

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
    lost_messages : int
        Messages known to be lost: the summary's count less those read, or
        (files with message indexes) those the indexes of the damaged chunks
        list. What was never flushed before a crash is not counted: nothing
        in the file tells of it.
    lost_spans_ns : list of (int, int)
        Log-time ranges of the damaged chunks (first, last message).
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
    lost_messages: int = 0
    lost_spans_ns: list[tuple[int, int]] = field(default_factory=list)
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

    @property
    def lost_s(self) -> float:
        """Seconds of data in the damaged chunks (their log-time spans)."""
        return sum(b - a for a, b in self.lost_spans_ns) / 1e9

    @property
    def needs_recovery(self) -> bool:
        """Whether ``mcap``'s own readers would fail on the file.

        True for a file without footer or summary, with damaged chunks, or
        whose summary disagrees with its messages: ``handtool recording
        recover IN -o OUT`` writes a complete copy.
        """
        return (
            not self.complete
            or not self.has_summary
            or self.bad_chunks > 0
            or (
                self.expected_messages is not None
                and self.expected_messages != self.messages
            )
        )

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
            text += (
                f"; {self.bad_chunks} corrupt chunks skipped ({self.lost_messages:,} "
                f"messages, {self.lost_s:.2f} s)"
            )
        if self.needs_recovery:
            text += (
                "; other MCAP readers need a repaired copy: handtool recording "
                "recover IN -o OUT"
            )
        return text + "."


def decompress(chunk: Chunk) -> bytes:
    """The records of one chunk, checked against its CRC."""
    if chunk.compression == "zstd":
        import zstandard

        data = zstandard.ZstdDecompressor().decompress(
            chunk.data, max_output_size=chunk.uncompressed_size
        )
    elif chunk.compression == "lz4":
        import lz4.frame

        data = lz4.frame.decompress(chunk.data)
    elif chunk.compression == "":
        data = bytes(chunk.data)
    else:
        raise ValueError(f"unknown compression {chunk.compression!r}")
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise ValueError("CRC mismatch")
    return data


def _chunk_records(data: bytes) -> Iterator[tuple[str, Any]]:
    view = memoryview(data)
    pos, end = 0, len(data)
    while pos + 9 <= end:
        opcode, length = _HEAD.unpack_from(view, pos)
        body = pos + 9
        if body + length > end:
            raise ValueError("record runs past the end of its chunk")
        if opcode == Opcode.MESSAGE:
            cid, seq, log_time, pub = _MSG.unpack_from(view, body)
            yield (
                "message",
                RawMessage(
                    cid, seq, log_time, pub, bytes(view[body + 22 : body + length])
                ),
            )
        elif opcode == Opcode.CHANNEL:
            yield (
                "channel",
                Channel.read(ReadDataStream(io.BytesIO(view[body : body + length]))),
            )
        elif opcode == Opcode.SCHEMA:
            yield (
                "schema",
                Schema.read(ReadDataStream(io.BytesIO(view[body : body + length]))),
            )
        pos = body + length


def scan_records(path: str | Path, report: RecoveryReport) -> Iterator[tuple[str, Any]]:
    """Yield ``(kind, record)`` for every readable record of an MCAP file.

    Kinds: ``"schema"`` (:class:`mcap.records.Schema`), ``"channel"``,
    ``"message"`` (:class:`RawMessage`), ``"metadata"``, ``"attachment"``.
    A damaged chunk is skipped (and the messages its index lists counted
    lost), a cut-off record ends the scan; ``report`` says what happened.
    Summary records (repeated schemas and channels, indexes) are only
    checked, not yielded twice.

    Raises
    ------
    RecordingError
        The file does not start with the MCAP magic.
    """
    size = report.file_bytes
    pending_bad: tuple[int, int] | None = None  # a damaged chunk's byte offset
    with open(path, "rb") as f:
        if f.read(8) != _MAGIC:
            raise RecordingError(
                f"{str(path)!r} is not an MCAP file (bad magic); is it a recording?"
            )
        pos = 8
        footer = False
        in_summary = False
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
                    pending_bad = None
                    try:
                        records = list(_chunk_records(decompress(Chunk.read(stream))))
                    except Exception as err:  # a broken chunk must not stop the rest
                        report.bad_chunks += 1
                        report.problems.append(
                            f"chunk at byte {pos} is damaged ({err}); skipped"
                        )
                        if len(body) >= 16:
                            report.lost_spans_ns.append(
                                _CHUNK_TIMES.unpack_from(body, 0)
                            )
                        pending_bad = (pos, 0)
                        records = []
                    yield from records
                elif opcode == Opcode.MESSAGE_INDEX:
                    if pending_bad is not None:
                        report.lost_messages += len(MessageIndex.read(stream).records)
                elif in_summary and opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                    pass
                elif opcode == Opcode.CHANNEL:
                    yield "channel", Channel.read(stream)
                elif opcode == Opcode.SCHEMA:
                    yield "schema", Schema.read(stream)
                elif opcode == Opcode.MESSAGE:
                    cid, seq, log_time, pub = _MSG.unpack_from(body, 0)
                    yield "message", RawMessage(cid, seq, log_time, pub, body[22:])
                elif opcode == Opcode.METADATA:
                    yield "metadata", Metadata.read(stream)
                elif opcode == Opcode.ATTACHMENT:
                    yield "attachment", Attachment.read(stream)
                elif opcode == Opcode.DATA_END:
                    report.has_summary = True  # the summary follows; checked below
                    in_summary = True
                elif opcode == Opcode.STATISTICS:
                    report.expected_messages = Statistics.read(stream).message_count
                elif opcode == Opcode.FOOTER:
                    footer = True
            except Exception as err:  # a damaged record is skipped, not fatal
                report.problems.append(
                    f"record (opcode {opcode:#04x}) at byte {pos} is damaged ({err!r}); "
                    "skipped"
                )
            if opcode not in (Opcode.CHUNK, Opcode.MESSAGE_INDEX):
                pending_bad = None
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
    report.has_summary = report.has_summary and report.expected_messages is not None
