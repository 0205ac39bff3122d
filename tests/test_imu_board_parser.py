"""The board parser: resynchronisation, counting, sequence bookkeeping."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from handtool.devices.imu_board import BoardParser
from handtool.devices.imu_board.codec import (
    encode_legacy_calibration,
    encode_legacy_frame,
    encode_v1_frame,
    encode_v1_info,
)

N = 12
IDENT = [16384, 0, 0, 0] * N


def v1(seq, *, t=None, hx=None, q=IDENT, cal=None):
    return encode_v1_frame(
        seq=seq,
        time_us=10_000 * seq if t is None else t,
        q=q,
        cal=[255] * N if cal is None else cal,
        hx=hx,
    )


def legacy(counts, q=(-1000, -1000, -7000, -7000)):
    return encode_legacy_frame(counts, [q] * N)


# --------------------------------------------------------------- resync
def test_garbage_truncated_and_overlong_lines_are_counted_and_kept():
    p = BoardParser(max_line=600)
    data = (
        v1(0)
        + b"\x00\x01noise\n"  # garbage line
        + v1(1)[:150]  # truncated (no checksum), then a newline
        + b"\n"
        + b"x" * 2000  # over-long run without newline
        + b"\n"
        + b"junk"  # garbage glued in front of a frame
        + v1(2)
        + legacy(5)[:299]  # the legacy firmware's 300-byte buffer
        + b"\n"
        + v1(3)
    )
    frames = p.feed(data)
    assert len(legacy(5)) > 300
    assert [f.counter for f in frames] == [0, 2, 3]
    reasons = [r.reason for r in p.corrupt_log]
    assert p.corrupt == len(p.corrupt_log) >= 5
    assert any("truncated" in r for r in reasons)
    assert any("over-long" in r for r in reasons)
    assert any("garbage before a line" in r for r in reasons)
    assert any("300-byte buffer" in r for r in reasons)
    # Every byte that did not decode is in the log.
    kept = b"".join(r.raw for r in p.corrupt_log)
    for piece in (b"\x00\x01noise", v1(1)[:150], b"junk", legacy(5)[:299]):
        assert piece in kept
    assert kept.count(b"x") == 2000  # reported in pieces of at most max_line
    # The gap left by the truncated frame 1 counts as dropped.
    assert p.dropped == 1


def test_chunking_does_not_change_the_result():
    data = b"".join([v1(i, hx=(i, 100 + i, 9_000 * i)) for i in range(20)])
    whole = BoardParser().feed(data)
    p = BoardParser()
    split = [f for i in range(len(data)) for f in p.feed(data[i : i + 1])]
    assert [f.counter for f in split] == [f.counter for f in whole] == list(range(20))
    assert p.corrupt == 0


def test_flush_reports_a_partial_last_line():
    p = BoardParser()
    assert p.feed(v1(0)[:-2]) == []  # complete line without its newline
    assert [f.counter for f in p.flush()] == [0]
    p.feed(v1(1)[:50])
    assert p.flush(reason="connection lost mid-line") == []
    assert "connection lost mid-line" in p.corrupt_log[-1].reason
    assert p.blank == 0


def test_flush_with_nothing_pending_counts_nothing():
    p = BoardParser()
    assert p.flush() == [] and p.flush(reason="port closed") == []
    p.feed(v1(0))  # ends with its newline: nothing left over
    assert p.flush() == []
    assert (p.blank, p.corrupt, p.frames) == (0, 0, 1)


def test_forced_dialect_rejects_the_other():
    p = BoardParser(dialect="v1")
    assert p.feed(legacy(1) + v1(0))[0].dialect == "v1"
    assert p.corrupt == 1 and "expects dialect='v1'" in p.corrupt_log[0].reason
    with pytest.raises(ValueError, match="dialect='nope'"):
        BoardParser(dialect="nope")


def test_blank_lines_are_counted_not_corrupt():
    p = BoardParser()
    p.feed(b"\r\n\n  \n" + v1(0))
    assert (p.blank, p.corrupt, p.frames) == (3, 0, 1)


# ------------------------------------------------------------- counters
def test_sequence_gaps_duplicates_wrap_and_restart():
    p = BoardParser()
    frames = p.feed(b"".join(v1(s) for s in [10, 11, 11, 14]))
    # 11 repeated is a duplicate and not delivered; 12 and 13 were lost.
    assert [f.counter for f in frames] == [10, 11, 14]
    assert (p.duplicates, p.dropped) == (1, 2)
    # A reboot: sequence and clock start again; counters keep increasing.
    more = p.feed(v1(0, t=5) + v1(1, t=15))
    assert [f.counter for f in more] == [15, 16]
    assert (p.restarts, p.dropped) == (1, 2)
    # The 32-bit sequence wraps; the counter does not.
    p = BoardParser()
    seqs = [2**32 - 2, 2**32 - 1, 0, 2]
    frames = p.feed(b"".join(v1(s, t=100 * i) for i, s in enumerate(seqs)))
    assert [f.counter for f in frames] == [2**32 - 2, 2**32 - 1, 2**32, 2**32 + 2]
    assert (p.dropped, p.restarts) == (1, 0)


def test_hx711_counter_new_samples_and_gaps():
    p = BoardParser()
    hx = [None, (0, 100, 5), (0, 100, 5), (1, 120, 15), (4, 90, 45)]
    frames = p.feed(b"".join(v1(i, hx=h) for i, h in enumerate(hx)))
    assert [f.hx711_new for f in frames] == [False, True, False, True, True]
    assert [f.hx711_counter for f in frames] == [-1, 0, 0, 1, 4]
    assert [f.hx711_time_us for f in frames] == [-1, 5, 5, 15, 45]
    assert p.hx711_dropped == 2
    records = [f.stream_records() for f in frames]
    assert [("hx711" in r) for r in records] == [False, True, False, True, True]
    assert records[3]["hx711"] == (1, {"counts": 120, "device_time_us": 15})
    imu_counter, imu = records[0]["imu"]
    assert imu_counter == 0
    assert set(imu) == {"quaternion", "calibration", "valid", "device_time_us"}


def test_legacy_counters_calibration_and_held_hx711():
    p = BoardParser()
    data = (
        legacy(7)
        + encode_legacy_calibration(3, (3, 2, 1, 0))
        + legacy(7)
        + legacy(9)
        + encode_v1_info({"fw": "ignored by legacy"})
    )
    frames = p.feed(data)
    assert [f.counter for f in frames] == [0, 1, 2]  # host-side count
    assert [f.hx711_new for f in frames] == [True, False, True]
    assert [f.hx711_counter for f in frames] == [0, 0, 1]
    assert frames[0].calibration[3].tolist() == [0, 0, 0, 0]  # unknown yet: 0
    assert frames[1].calibration[3].tolist() == [3, 2, 1, 0]
    assert all(f.device_time_us == -1 and f.dialect == "legacy" for f in frames)
    assert p.info == {"fw": "ignored by legacy"}


def test_out_of_range_values_lose_their_sensor_not_the_frame():
    p = BoardParser()
    bad = v1(0, cal=[300] + [0] * (N - 1))  # the regex takes 3 digits, 300 > 255
    frames = p.feed(bad + v1(1))
    assert [f.counter for f in frames] == [1] and p.corrupt == 1
    # The regex takes 5-digit components; int16 holds -32768..32767. One
    # component beyond it makes that sensor invalid; the frame is delivered.
    for seq, value in enumerate((40000, 32768, -32769, -99999), start=2):
        q = list(IDENT)
        q[4 * 5 + seq % 4] = value
        (frame,) = p.feed(v1(seq, q=q, hx=(seq, 0, 0)))  # canonical: fast path
        assert not frame.valid[5] and frame.valid.sum() == N - 1
        assert np.isnan(frame.quaternions[5]).all()
    assert p.corrupt == 1 and p.partial == 4 and p.bad_entries[5] == 4
    legacy_bad = encode_legacy_frame(
        5, [(0, 0, 40000, 7071)] + [(0, 0, 7071, 7071)] * 11
    )
    (frame,) = p.feed(legacy_bad)
    assert not frame.valid[0] and frame.valid[1:].all() and p.bad_entries[0] == 1
    # The int16 limits themselves are in range: the frame comes, not valid.
    edge = list(IDENT)
    edge[0:8] = [-32768, 0, 0, 0, 32767, 0, 0, 0]
    (frame,) = p.feed(v1(10, q=edge))
    assert p.corrupt == 1 and frame.valid[:3].tolist() == [False, False, True]


def test_a_legacy_line_without_sensor_5_gives_11_valid_sensors():
    p = BoardParser()
    line = encode_legacy_frame(7, [(0, 0, 7071, 7071)] * N)
    lines = line.replace(b',"S5":[0,0,7071,7071]', b"") * 100
    frames = p.feed(lines)
    assert len(frames) == 100 and p.corrupt == 0
    assert all(f.valid.sum() == 11 and not f.valid[5] for f in frames)
    assert p.partial == 100 and p.bad_entries.tolist() == [0] * 5 + [100] + [0] * 6


def test_text_lines_are_text_not_corrupt():
    p = BoardParser()
    frames = p.feed(
        b"Glove IMU board starting\r\nSensor 3: BNO055 detected\r\n"
        + v1(1)
        + b'\xff\xfe junk\r\n,"S5":[1,2,3,4]}\r\n12345\r\n'
    )
    assert len(frames) == 1 and p.text == 2 and p.corrupt == 3
    assert list(p.text_log) == [
        b"Glove IMU board starting",
        b"Sensor 3: BNO055 detected",
    ]


def test_frames_are_read_only():
    f = BoardParser().feed(v1(0))[0]
    with pytest.raises(ValueError, match="read-only"):
        f.quaternions[0, 0] = 2.0


# ----------------------------------------------------------- hypothesis
@given(st.binary(max_size=3000), st.integers(1, 700))
def test_random_bytes_never_raise(data, chunk):
    p = BoardParser()
    for i in range(0, len(data), chunk):
        p.feed(data[i : i + chunk])
    p.flush()
    assert p.corrupt == len(p.corrupt_log)


_prefix = st.sampled_from(
    [v1(99)[:k] for k in (1, 40, 200, len(v1(99)) - 3)]
    + [legacy(3)[:120], legacy(3)[:-3]]
)
_noise = st.binary(min_size=1, max_size=300).filter(lambda b: b.strip())
garbage = _prefix | _noise | (_noise.map(lambda b: b + b"\n"))


@given(
    st.lists(st.tuples(st.booleans(), garbage), min_size=1, max_size=12),
    st.integers(1, 600),
    st.sampled_from(["v1", "legacy"]),
)
def test_no_valid_frame_after_a_corrupt_one_is_lost(plan, chunk, dialect):
    """Garbage of any kind before a line never costs that line."""
    lines, data = [], b""
    for i, (corrupt_first, junk) in enumerate(plan):
        if corrupt_first:
            data += junk
        if dialect == "v1":
            line = v1(i, hx=(i, i, i))
        else:
            a = 0.1 * i + 0.3  # a = 0 would be the "missing sensor" pattern
            line = legacy(i, (0, 0, round(1e4 * np.sin(a)), round(1e4 * np.cos(a))))
        lines.append(line)
        data += line
    p = BoardParser()
    frames = []
    for k in range(0, len(data), chunk):
        frames += p.feed(data[k : k + chunk])
    frames += p.flush()
    assert len(frames) == len(plan)
    if dialect == "v1":
        assert [f.counter for f in frames] == list(range(len(plan)))
    else:
        assert [f.hx711_counts for f in frames] == list(range(len(plan)))
    assert p.dropped == 0
    # Nothing silently dropped: every non-blank junk left a corrupt record
    # (or, printable text on a line of its own, counts as a text line).
    seen = p.corrupt + p.text
    assert seen >= 1 if any(c for c, _ in plan) else seen == 0
    assert np.isfinite(np.stack([f.quaternions for f in frames])).all()


_run = st.binary(min_size=1, max_size=120).filter(lambda b: b"\n" not in b)


@given(
    st.lists(st.one_of(st.none(), _run), min_size=1, max_size=8),
    st.lists(st.integers(0, 10_000), max_size=6),
)
def test_a_junk_run_before_a_v1_line_costs_no_line_at_any_split(runs, splits):
    """Junk with no newline glued in front of a line, read in any pieces
    (the run split from its line, inside itself, inside the line): every
    line is delivered, every run with a non-blank byte is one corrupt record."""
    data = b"".join((junk or b"") + v1(i, hx=(i, i, i)) for i, junk in enumerate(runs))
    cuts = sorted({c % (len(data) + 1) for c in splits})
    p = BoardParser()
    frames = []
    for a, b in zip([0, *cuts], [*cuts, len(data)], strict=True):
        frames += p.feed(data[a:b])
    frames += p.flush()
    assert [f.counter for f in frames] == list(range(len(runs)))
    assert p.dropped == 0 and all(f.valid.all() for f in frames)
    assert p.corrupt == sum(1 for junk in runs if junk and junk.strip())


def test_salvage_keeps_the_complete_sensors_of_a_cut_legacy_line():
    q = [(-1000, -1000, -7000, -7000)] * N
    q[1] = (0, 0, 0, 10000)  # missing, stays missing
    cut = encode_legacy_frame(42, q)[:299] + b"\n"
    assert BoardParser().feed(cut) == []  # default: counted, no frame
    p = BoardParser(salvage_truncated=True)
    frame, after = p.feed(cut + legacy(43))
    (kept,) = [r.reason for r in p.corrupt_log]
    whole = cut.count(b"]") - 1  # sensors that arrived complete
    assert f"salvaged {whole - 1} of 12 sensors" in kept
    assert frame.valid.tolist() == [i < whole and i != 1 for i in range(N)]
    assert (frame.hx711_counts, after.hx711_counts) == (42, 43)
    assert (frame.counter, after.counter, p.corrupt) == (0, 1, 1)
    # v1 lines are never salvaged: without the checksum nothing is trusted.
    assert BoardParser(salvage_truncated=True).feed(v1(0)[:200] + b"\n") == []


@given(
    st.integers(1, 16).filter(lambda k: k != N),
    st.integers(0, 40),
    st.integers(1, 600),
)
def test_a_v1_board_with_another_sensor_count_keeps_its_frames(k, start, chunk):
    """The emulator's bytes of a k-sensor board, read by a 12-sensor parser."""
    from handtool.devices.imu_board import BoardEmulator, demo_streams

    imu, hx = demo_streams(60, n_sensors=k)
    emu = BoardEmulator(imu=imu, hx711=hx, dialect="v1")
    lines = [emu.frame_line(i) for i in range(start, start + 8)]
    data = b"".join(lines)
    p = BoardParser(n_sensors=N)
    frames = []
    for i in range(0, len(data), chunk):
        frames += p.feed(data[i : i + chunk])
    # every line is a frame: its number, clock and HX711 sample are kept,
    # none of its sensors (which one is which is unknown)
    assert len(frames) == len(lines) and p.corrupt == 0 and p.dropped == 0
    first = frames[0].counter
    assert [f.counter for f in frames] == list(range(first, first + len(lines)))
    assert not any(f.valid.any() for f in frames)
    sent = [json.loads(line.rsplit(b"*", 1)[0])["hx"] for line in lines]
    assert [f.hx711_counts for f in frames if f.hx711_new] == [
        s[1] for s, prev in zip(sent, [None, *sent], strict=False) if s != prev
    ]
    assert p.partial == len(lines) and (p.bad_entries == len(lines)).all()
