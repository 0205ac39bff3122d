"""Line codecs of the glove board: both dialects, round trips, rejections."""

from __future__ import annotations

import json
import zlib

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from handtool.devices.imu_board import BoardParser
from handtool.devices.imu_board.codec import (
    LEGACY_MISSING,
    decode_line,
    encode_legacy_calibration,
    encode_legacy_frame,
    encode_v1_frame,
    encode_v1_info,
    line_crc,
)
from handtool.exceptions import ProtocolError

N = 12
int16 = st.integers(-32768, 32767)
u32 = st.integers(0, 2**32 - 1)
u64 = st.integers(0, 2**64 - 1)
hx_counts = st.integers(-(2**23), 2**23 - 1)


#: Values the canonical-line regex takes (5 digits) but int16 does not hold.
out_of_int16 = st.integers(32768, 99999) | st.integers(-99999, -32769)


@st.composite
def v1_frames(draw, n=N, *, out_of_range=False):
    q = draw(st.lists(int16, min_size=4 * n, max_size=4 * n))
    if out_of_range:  # one or more components beyond int16, anywhere
        for i in draw(st.lists(st.integers(0, 4 * n - 1), min_size=1, max_size=3)):
            q[i] = draw(out_of_int16)
    return {
        "seq": draw(u32),
        "time_us": draw(u64),
        "q": q,
        "cal": draw(st.lists(st.integers(0, 255), min_size=n, max_size=n)),
        "hx": draw(st.none() | st.tuples(u32, hx_counts, u64)),
    }


def reseal(body: bytes) -> bytes:
    return body + b"*" + line_crc(body).encode() + b"\r\n"


def test_crc_is_crc32_iso_hdlc():
    # The standard check value, so firmware authors can test their CRC.
    assert line_crc(b"123456789") == "CBF43926"
    assert int(line_crc(b'{"v":1}'), 16) == zlib.crc32(b'{"v":1}')


@given(v1_frames())
def test_v1_round_trip(f):
    line = encode_v1_frame(**f)
    assert line.endswith(b"\r\n") and len(line) <= 1024
    d = decode_line(line)
    assert (d.kind, d.dialect, d.seq, d.time_us, d.q, d.cal) == (
        "frame",
        "v1",
        f["seq"],
        f["time_us"],
        f["q"],
        f["cal"],
    )
    assert d.hx == f["hx"]
    # The canonical line is plain JSON once the checksum is cut off.
    body = line.rstrip()[:-9]
    assert json.loads(body)["seq"] == f["seq"]


@given(v1_frames() | v1_frames(out_of_range=True))
def test_parser_fast_path_agrees_with_decode_line(f):
    """The regex fast path and the JSON decoder read canonical lines alike,
    and lose alike the sensors with components beyond int16 (not valid, the
    rest of the frame kept)."""
    line = encode_v1_frame(**f)
    # Same content, not canonical (spaces, keys reordered but "v" first):
    # only the JSON path reads it.
    obj = json.loads(line.rstrip()[:-9])
    v = obj.pop("v")
    loose = reseal(json.dumps({"v": v, **dict(reversed(list(obj.items())))}).encode())
    p_fast, p_slow = BoardParser(), BoardParser()
    fast, slow = p_fast.feed(line), p_slow.feed(loose)
    q = f["q"]
    bad = [
        i
        for i in range(N)
        if not all(-32768 <= c <= 32767 for c in q[4 * i : 4 * i + 4])
    ]
    assert decode_line(line).bad_entries == bad
    assert len(fast) == len(slow) == 1
    assert p_fast.bad_entries.tolist() == p_slow.bad_entries.tolist()
    assert np.flatnonzero(p_fast.bad_entries).tolist() == bad
    assert not fast[0].valid[bad].any()
    assert p_fast.corrupt == p_slow.corrupt == 0
    a, b = fast[0], slow[0]
    np.testing.assert_array_equal(a.quaternions, b.quaternions)
    np.testing.assert_array_equal(a.valid, b.valid)
    np.testing.assert_array_equal(a.calibration, b.calibration)
    assert (a.counter, a.device_time_us, a.hx711_counts, a.hx711_new) == (
        b.counter,
        b.device_time_us,
        b.hx711_counts,
        b.hx711_new,
    )


@given(
    st.lists(st.tuples(int16, int16, int16, int16), min_size=N, max_size=N),
    hx_counts,
)
def test_legacy_round_trip_turns_scalar_first(q_xyzw, counts):
    line = encode_legacy_frame(counts, q_xyzw)
    d = decode_line(line)
    assert d.dialect == "legacy" and d.hx == (-1, counts, -1)
    for i, (x, y, z, w) in enumerate(q_xyzw):
        if (x, y, z, w) == LEGACY_MISSING:
            assert i in d.missing and d.q[4 * i : 4 * i + 4] == [0, 0, 0, 0]
        else:
            assert d.q[4 * i : 4 * i + 4] == [w, x, y, z]
    # Fast path and JSON path give the same frame.
    spaced = line.replace(b",", b", ")
    a, b = BoardParser().feed(line)[0], BoardParser().feed(spaced)[0]
    np.testing.assert_array_equal(a.quaternions, b.quaternions)
    np.testing.assert_array_equal(a.valid, b.valid)


def test_legacy_missing_sensor_is_flagged_never_identity():
    q = [(0, 0, 0, 10000)] * N
    q[3] = (0, 0, 7071, 7071)
    frame = BoardParser().feed(encode_legacy_frame(5, q))[0]
    assert frame.valid.tolist() == [i == 3 for i in range(N)]
    assert np.isnan(frame.quaternions[0]).all()
    np.testing.assert_allclose(frame.quaternions[3], [0.70710678, 0, 0, 0.70710678])


def test_v1_zero_quaternion_is_invalid_and_norm_tolerance_applies():
    q = [16384, 0, 0, 0] * N
    q[4:8] = [0, 0, 0, 0]  # sensor 1 not read
    q[8:12] = [8000, 0, 0, 0]  # sensor 2 far from unit norm
    frame = BoardParser().feed(
        encode_v1_frame(seq=0, time_us=0, q=q, cal=[0] * N, hx=None)
    )[0]
    assert frame.valid[:3].tolist() == [True, False, False]
    assert np.isnan(frame.quaternions[1:3]).all()
    assert not frame.hx711_new and "hx711" not in frame.stream_records()


def test_calibration_byte_decodes_to_sys_gyro_accel_mag():
    cal = [0b11_10_01_00] + [0] * (N - 1)
    line = encode_v1_frame(seq=0, time_us=0, q=[16384, 0, 0, 0] * N, cal=cal, hx=None)
    frame = BoardParser().feed(line)[0]
    assert frame.calibration[0].tolist() == [3, 2, 1, 0]
    assert frame.calibration.dtype == np.uint8


def test_legacy_calibration_lines():
    d = decode_line(encode_legacy_calibration(8, (3, 2, 1, 0)))
    assert (d.kind, d.calibration) == ("calibration", {8: (3, 2, 1, 0)})
    with pytest.raises(ProtocolError, match="board has 12"):
        decode_line(b'{"C12":[3,3,3,3]}')


def test_info_line_allows_floats():
    d = decode_line(encode_v1_info({"fw": "x 1.0", "rate_hz": 99.5}))
    assert d.kind == "info" and d.info["rate_hz"] == 99.5


GOOD = encode_v1_frame(
    seq=1, time_us=2, q=[16384, 0, 0, 0] * N, cal=[255] * N, hx=(1, 2, 3)
)


@pytest.mark.parametrize(
    ("line", "match"),
    [
        (GOOD[:200], "checksum"),
        (GOOD.replace(b'"seq":1', b'"seq":2'), "checksum mismatch"),
        (GOOD.rstrip()[:-8] + b"0x" + GOOD.rstrip()[-6:], "not 8 hex digits"),
        (reseal(b'{"v":2,"seq":1}'), "version 2 is not supported"),
        (reseal(b'{"v":1,"seq":1}'), "lacks key 't'"),
        (reseal(GOOD.rstrip()[:-9].replace(b'"seq":1', b'"seq":1.5')), "non-integer"),
        (reseal(GOOD.rstrip()[:-9].replace(b'"seq":1', b'"seq":-1')), "'seq'"),
        (
            reseal(GOOD.rstrip()[:-9].replace(b"16384,", b'"16384",', 1)),
            "integers only",
        ),
        (reseal(GOOD.rstrip()[:-9].replace(b"16384,", b"true,", 1)), "integers only"),
        (reseal(GOOD.rstrip()[:-9].replace(b"[1,2,3]", b"[1,9000000,3]")), "24 bits"),
        (b'{"SC":[],"S0":[1]}', "no usable entry"),
        (b'{"SC":[1,2]' + GOOD[100:], "not a JSON"),
        (b'{"XX":[1]}', "unknown keys"),
        (b"\xff\xfe", "does not start"),
        (b'{"SC":[NaN]}', "not a JSON"),
    ],
)
def test_bad_lines_raise_protocol_error_with_their_bytes(line, match):
    with pytest.raises(ProtocolError, match=match) as info:
        decode_line(line)
    assert info.value.raw == line.strip()


def test_a_missing_or_malformed_sensor_entry_costs_that_sensor_only():
    line = encode_legacy_frame(1, [(0, 0, 7071, 7071)] * N)
    without_s5 = line.replace(b',"S5":[0,0,7071,7071]', b"")
    d = decode_line(without_s5)
    assert d.bad_entries == [5] and d.hx == (-1, 1, -1)
    assert d.q[20:24] == [0, 0, 0, 0] and d.q[24:28] == [7071, 0, 0, 7071]
    malformed = line.replace(b'"S2":[0,0,7071,7071]', b'"S2":[0,7071,"x"]')
    assert decode_line(malformed).bad_entries == [2]
    no_sc = line.replace(b'"SC":[1],', b"")
    assert decode_line(no_sc).hx is None and decode_line(no_sc).bad_entries == []
    # v1: a component outside int16 loses its sensor (the CRC held).
    body = GOOD.rstrip()[:-9].replace(b"16384,", b"40000,", 1)
    d = decode_line(reseal(body))
    assert d.bad_entries == [0] and d.q[:4] == [0, 0, 0, 0]
