"""Files every MCAP reader opens: summaries, indexes, recovery, old formats.

The SIGKILL case (a recording process killed, its file recovered) is in
``test_recording.py``, beside the other crash tests.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.reader import NonSeekingReader, SeekingReader, make_reader

from handtool.cli import main
from handtool.exceptions import RecordingError
from handtool.recording import (
    SessionWriter,
    read_session,
    recover_recording,
    write_session,
)
from recording_helpers import assert_same_stream, make_streams

DATA = Path(__file__).parent / "data"


def mcap_counts(path: Path) -> dict[str, int]:
    """Messages per reader of the ``mcap`` library; every one must agree."""
    out = {}
    with open(path, "rb") as f:
        out["make_reader"] = sum(1 for _ in make_reader(f).iter_messages())
    with open(path, "rb") as f:
        reader = SeekingReader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes
        assert summary.statistics.message_count == sum(
            summary.statistics.channel_message_counts.values()
        )
        out["summary"] = summary.statistics.message_count
        out["seeking"] = sum(1 for _ in reader.iter_messages())
        out["seeking, reversed"] = sum(1 for _ in reader.iter_messages(reverse=True))
    with open(path, "rb") as f:
        out["non-seeking"] = sum(1 for _ in NonSeekingReader(f).iter_messages())
    return out


@pytest.fixture(scope="module")
def flushed(tmp_path_factory) -> tuple[Path, dict]:
    """A finished file of many small chunks, as the recorder writes them."""
    streams = make_streams(1.5)
    path = tmp_path_factory.mktemp("rec") / "flushed.mcap"
    w = SessionWriter(path, fsync=False, compression="none").open()
    w.write_metadata("handtool.session", {"notes": "chunks"})
    w.write_attachment("note.txt", "hello", "text/plain")
    rows = sorted(
        (int(s.host_ns[i]), name, i)
        for name, s in streams.items()
        for i in range(len(s))
    )
    for k, (t, name, i) in enumerate(rows):
        s = streams[name]
        w.write_sample(
            name, t, int(s.counter[i]), {f: v[i] for f, v in s.fields.items()}
        )
        if k % 20 == 19:
            w.flush()
    w.close()
    return path, streams


def test_a_finished_file_opens_with_every_mcap_reader(flushed):
    path, _ = flushed
    report = read_session(path).report
    assert not report.needs_recovery and report.chunks > 10, report
    counts = mcap_counts(path)
    assert set(counts.values()) == {report.messages}, counts


def test_recover_repairs_a_cut_file_for_every_reader(tmp_path, flushed):
    path, streams = flushed
    raw = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(raw[: len(raw) * 2 // 3])  # the file a crash leaves
    before = read_session(cut)
    assert before.report.needs_recovery
    assert "recording recover" in str(before.report)
    with open(cut, "rb") as f, pytest.raises(Exception):  # noqa: B017, PT011
        list(SeekingReader(f).iter_messages())
    out = tmp_path / "fixed.mcap"
    report = recover_recording(cut, out)
    assert not report.complete and report.messages == before.report.messages
    assert set(mcap_counts(out).values()) == {report.messages}
    after = read_session(out)
    assert not after.report.needs_recovery and after.report.problems == []
    for name, s in before.streams.items():
        assert_same_stream(after.streams[name], s)
        n = len(s)
        np.testing.assert_array_equal(s.counter, streams[name].counter[:n])
    assert after.metadata["handtool.recovery"]["source_complete"] == "false"
    assert after.attachments["note.txt"] == b"hello" and after.notes == "chunks"


def test_recover_skips_a_damaged_chunk_and_says_what_was_lost(tmp_path, flushed):
    path, _ = flushed
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0xFF  # one flipped byte inside one chunk
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(raw))
    full = read_session(path).report.messages
    report = recover_recording(bad, tmp_path / "fixed.mcap")
    assert report.bad_chunks == 1 and 0 < report.lost_messages < 100
    assert report.messages + report.lost_messages == full
    assert len(report.lost_spans_ns) == 1 and 0 < report.lost_s < 0.5
    assert set(mcap_counts(tmp_path / "fixed.mcap").values()) == {report.messages}


def test_recover_refuses_to_overwrite_and_leaves_no_partial_output(tmp_path, flushed):
    path, _ = flushed
    out = tmp_path / "out.mcap"
    out.write_bytes(b"precious")
    with pytest.raises(RecordingError, match="--overwrite"):
        recover_recording(path, out)
    assert out.read_bytes() == b"precious"
    with pytest.raises(RecordingError, match="damaged file itself"):
        recover_recording(path, path, overwrite=True)
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        recover_recording(junk, tmp_path / "new.mcap")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["junk.mcap", "out.mcap"]


def test_recover_command(tmp_path, flushed, capsys):
    path, _ = flushed
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:-5000])
    out = tmp_path / "fixed.mcap"
    args = ["recording", "recover", str(cut), "-o", str(out)]
    assert main(args) == 0
    done = capsys.readouterr()
    assert done.out.strip() == str(out)
    assert "UNFINISHED" in done.err and "recovered" in done.err
    assert not read_session(out).report.needs_recovery
    assert main(args) == 1
    assert "--overwrite" in capsys.readouterr().err
    assert main(["recording", "check", str(cut)]) == 0
    assert "recording recover" in capsys.readouterr().err


def test_files_of_the_first_format_still_read():
    """JSON messages (format 1): a small file written by an earlier version."""
    rec = read_session(DATA / "session_format1.mcap")
    assert rec.report.complete and rec.report.problems == []
    assert rec.notes == "format 1 fixture"
    want = make_streams(0.5, seed=3)
    assert set(rec.streams) == {"imu", "hx711", "polaris"}
    for name, s in want.items():
        assert_same_stream(rec.streams[name], s)
    assert rec.logs["glove"][0][2] == "a log line"
    assert rec.corrupt["glove"][0].raw == b"\x00bad line"


def test_new_files_round_trip_through_recovery_unchanged(tmp_path):
    streams = make_streams(0.5, seed=4)
    path = write_session(tmp_path / "s.mcap", streams, fsync=False)
    report = recover_recording(path, tmp_path / "copy.mcap")
    assert report.complete and report.lost_messages == 0
    back = read_session(tmp_path / "copy.mcap")
    for name, s in streams.items():
        assert_same_stream(back.streams[name], s)
