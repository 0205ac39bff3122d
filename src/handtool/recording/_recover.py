"""Repairing a crashed or damaged recording into a complete MCAP file."""

from __future__ import annotations

import os
from pathlib import Path

from mcap.writer import CompressionType, Writer

from .._files import written_whole
from ..exceptions import RecordingError
from ._scan import RecoveryReport, scan_records
from ._writer import INDEX_TYPES

__all__ = ["recover_recording"]

_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}


def recover_recording(
    path: str | Path,
    output: str | Path,
    *,
    overwrite: bool = False,
    compression: str = "zstd",
) -> RecoveryReport:
    """Copy every readable record of a recording into a complete MCAP file.

    A recording killed mid-session has no summary and no footer, and one
    with a damaged chunk stops ``mcap``'s own readers at that chunk. The
    copy has every message, schema, channel, metadata record and attachment
    that could be read, a summary with statistics and chunk indexes, and a
    ``handtool.recovery`` metadata record saying what was lost, so every
    MCAP reader opens it. Like the ``mcap recover`` tool.

    Parameters
    ----------
    path : str or Path
        The damaged or unfinished file.
    output : str or Path
        The complete copy to write; written beside it under a temporary name
        and renamed when done, so a failure leaves no partial file.
    overwrite : bool, default=False
        Replace ``output`` if it exists.
    compression : {"zstd", "lz4", "none"}, default="zstd"

    Returns
    -------
    report : RecoveryReport
        What was read from ``path`` and what was lost.

    Raises
    ------
    RecordingError
        ``path`` is missing or not an MCAP file, ``output`` exists (without
        ``overwrite``) or is ``path`` itself.

    Examples
    --------
    >>> import tempfile, pathlib, numpy as np
    >>> from handtool.timeseries import Stream
    >>> from handtool.recording import write_session
    >>> s = Stream(name="hx711", host_ns=[0, 100], counter=[1, 2],
    ...            fields={"counts": np.array([5, 6], np.int32)})
    >>> with tempfile.TemporaryDirectory() as d:
    ...     p = write_session(pathlib.Path(d) / "s.mcap", [s])
    ...     data = p.read_bytes()
    ...     _ = p.write_bytes(data[: len(data) - 600])  # as a crash leaves it
    ...     report = recover_recording(p, pathlib.Path(d) / "fixed.mcap")
    >>> report.complete, report.messages_by_topic
    (False, {'/hx711': 2})
    """
    path, output = Path(path), Path(output)
    if compression not in _COMPRESSION:
        raise ValueError(
            f"compression={compression!r} is not supported; use one of "
            f"{sorted(_COMPRESSION)!r}."
        )
    if not path.is_file():
        raise RecordingError(f"no recording at {str(path)!r}; check the path.")
    if output.exists() and output.resolve() == path.resolve():
        raise RecordingError(
            f"the output {str(output)!r} is the damaged file itself; write the "
            "repaired copy to another path."
        )
    if output.exists() and not overwrite:
        raise RecordingError(
            f"{str(output)!r} already exists; choose another output or pass "
            "--overwrite (overwrite=True) to replace it."
        )
    report = RecoveryReport(path=str(path), file_bytes=path.stat().st_size)
    with written_whole(output) as tmp, open(tmp, "wb") as f:
        _copy(path, f, report, _COMPRESSION[compression])
        f.flush()
        os.fsync(f.fileno())
    return report


def _copy(path: Path, f: object, report: RecoveryReport, compression: object) -> None:
    writer = Writer(f, compression=compression, index_types=INDEX_TYPES)  # type: ignore[arg-type]
    writer.start(profile="", library="handtool-recording (recovered)")
    schemas: dict[int, int] = {}
    channels: dict[int, int] = {}
    topics: dict[int, str] = {}
    counts: dict[int, int] = {}
    orphans = 0
    for kind, rec in scan_records(path, report):
        if kind == "message":
            cid = channels.get(rec.channel_id)
            if cid is None:
                orphans += 1
                continue
            writer.add_message(
                channel_id=cid,
                log_time=rec.log_time,
                publish_time=rec.publish_time,
                data=rec.data,
                sequence=rec.sequence,
            )
            counts[rec.channel_id] = counts.get(rec.channel_id, 0) + 1
            if report.first_ns is None or rec.log_time < report.first_ns:
                report.first_ns = rec.log_time
            if report.last_ns is None or rec.log_time > report.last_ns:
                report.last_ns = rec.log_time
        elif kind == "schema":
            if rec.id not in schemas:
                schemas[rec.id] = writer.register_schema(
                    name=rec.name, encoding=rec.encoding, data=rec.data
                )
        elif kind == "channel":
            if rec.id not in channels:
                channels[rec.id] = writer.register_channel(
                    topic=rec.topic,
                    message_encoding=rec.message_encoding,
                    schema_id=schemas.get(rec.schema_id, 0),
                    metadata=dict(rec.metadata),
                )
                topics[rec.id] = rec.topic
        elif kind == "metadata":
            writer.add_metadata(rec.name, dict(rec.metadata))
        elif kind == "attachment":
            writer.add_attachment(
                create_time=rec.create_time,
                log_time=rec.log_time,
                name=rec.name,
                media_type=rec.media_type,
                data=rec.data,
            )
    if orphans:
        report.lost_messages += orphans
        report.problems.append(
            f"{orphans} messages name a channel the file never declares; dropped"
        )
    report.messages = sum(counts.values())
    report.messages_by_topic = {topics[c]: n for c, n in sorted(counts.items())}
    if report.expected_messages is not None:  # a finished file knows its count
        report.lost_messages = max(
            report.lost_messages, report.expected_messages - report.messages
        )
    writer.add_metadata(
        "handtool.recovery",
        {
            "source": str(path),
            "source_complete": str(report.complete).lower(),
            "messages": str(report.messages),
            "lost_messages": str(report.lost_messages),
            "bad_chunks": str(report.bad_chunks),
            "lost_bytes": str(report.lost_bytes),
            "problems": "\n".join(report.problems),
        },
    )
    writer.finish()
