"""NDI Combined API codecs: CRC, commands, the reply reader, BX, TX, PHSR."""

from __future__ import annotations

import contextlib
import itertools
import math
import struct
import warnings

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from handtool.devices.polaris import ERROR_CODES
from handtool.devices.polaris._codec import check_options
from handtool.devices.polaris._errors import warning_from_reply
from handtool.devices.polaris.codec import (
    ReplyReader,
    ToolRecord,
    TrackingReply,
    crc16,
    crc16_hex,
    encode_bx,
    encode_command,
    encode_tx,
    error_from_reply,
    freeze_tag,
    parse_bx,
    parse_phsr,
    parse_tx,
)
from handtool.exceptions import ProtocolError

VECTORS = {
    "INIT:": "E3A5",
    "TSTART:": "5423",
    "TSTOP:": "2C14",
    "COMM:50000": "0048",
    "PHSR:01": "E03E",
    "PHRQ:*********1****": "A4C1",
    "PINIT:01": "31EA",
    "PENA:01D": "6D3B",
    "TX:0801": "C19B",
    "BX:0801": "00EC",
    "VER:0": "65EE",
    "RESET": "BE6F",
    "OKAY": "A896",
    "ERROR1E": "DCC3",
    "123456789": "BB3D",
}


def _bitwise_crc(data: bytes) -> int:
    crc = 0
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return crc


@pytest.mark.parametrize(("text", "crc"), VECTORS.items())
def test_crc_reference_vectors(text, crc):
    assert crc16_hex(text.encode()) == crc.encode()


@given(st.binary(max_size=300), st.binary(max_size=50))
def test_crc_matches_the_bitwise_definition_and_chains(a, b):
    assert crc16(a) == _bitwise_crc(a)
    assert crc16(b, crc16(a)) == crc16(a + b)
    # CRC-16/ARC residue: appending the CRC little-endian gives 0.
    assert crc16(a + crc16(a).to_bytes(2, "little")) == 0


def test_encode_command_both_syntaxes():
    assert encode_command("PHRQ", "*********1****") == b"PHRQ:*********1****A4C1\r"
    assert encode_command("COMM", "50000") == b"COMM:500000048\r"
    assert encode_command("TSTART", crc=False) == b"TSTART\r"
    assert encode_command("PINIT", "0A", crc=False) == b"PINIT 0A\r"


def ascii_reply(text: bytes) -> bytes:
    return text + crc16_hex(text) + b"\r"


# replies a device sends: status words, numbers, multi-line text, and BX frames
reply_texts = st.one_of(
    st.sampled_from(
        [b"OKAY", b"RESET", b"ERROR0C", b"WARNING02", b"0A", b"020A0310B031"]
    ),
    st.text(alphabet="0123456789ABCDEF+-\n :MISNGDABLE", min_size=1, max_size=60).map(
        str.encode
    ),
)


def records():
    q = st.tuples(*[st.floats(-1, 1, width=32)] * 4)
    p = st.tuples(*[st.floats(-3000, 3000, width=32)] * 3)
    ok = st.builds(
        ToolRecord,
        st.integers(1, 255),
        st.just("ok"),
        q,
        p,
        st.floats(0, 2, width=32),
        st.integers(0, 2**32 - 1),
        st.integers(0, 2**32 - 1),
    )
    missing = st.builds(
        ToolRecord,
        st.integers(1, 255),
        st.just("missing"),
        port_status=st.integers(0, 2**32 - 1),
        frame=st.integers(0, 2**32 - 1),
    )
    disabled = st.builds(ToolRecord, st.integers(1, 255), st.just("disabled"))
    return st.one_of(ok, missing, disabled)


bx_frames = st.builds(
    lambda tools, status: encode_bx(TrackingReply(tuple(tools), status)),
    st.lists(records(), max_size=5),
    st.integers(0, 0xFFFF),
)
replies = st.one_of(reply_texts.map(ascii_reply), bx_frames)


@given(st.lists(records(), max_size=6), st.integers(0, 0xFFFF))
def test_bx_round_trip(tools, status):
    frame = encode_bx(TrackingReply(tuple(tools), status))
    assert frame[:2] == b"\xc4\xa5"
    size = struct.unpack_from("<H", frame, 2)[0]
    assert len(frame) == size + 8
    got = parse_bx(frame[6:-2])
    assert got.system_status == status
    assert len(got.tools) == len(tools)
    for a, b in zip(tools, got.tools, strict=True):
        assert (a.handle, a.state) == (b.handle, b.state)
        if a.state == "disabled":
            continue
        assert (a.port_status, a.frame) == (b.port_status, b.frame)
        if a.state == "ok":
            np.testing.assert_array_equal(
                np.float32(a.quaternion), np.float32(b.quaternion)
            )
            np.testing.assert_array_equal(
                np.float32(a.translation), np.float32(b.translation)
            )
        else:
            assert math.isnan(b.error) and all(math.isnan(v) for v in b.quaternion)


def test_bx_with_passive_strays():
    strays = np.array([[1.0, 2.0, 3.0], [-4.0, 5.5, -1000.0]])
    frame = encode_bx(TrackingReply((ToolRecord(10, "disabled"),), 7, strays), 0x1801)
    got = parse_bx(frame[6:-2], 0x1801)
    np.testing.assert_array_equal(got.strays, strays)
    with pytest.raises(ProtocolError, match="left over"):
        parse_bx(frame[6:-2], 0x0801)


@given(st.lists(records(), max_size=6), st.integers(0, 0xFFFF))
def test_tx_round_trip_at_wire_resolution(tools, status):
    got = parse_tx(encode_tx(TrackingReply(tuple(tools), status)))
    assert got.system_status == status
    for a, b in zip(tools, got.tools, strict=True):
        assert (a.handle, a.state) == (b.handle, b.state)
        if a.state == "ok":
            assert np.allclose(a.quaternion, b.quaternion, atol=0.51e-4, rtol=0)
            assert np.allclose(a.translation, b.translation, atol=0.0051, rtol=0)
            assert (a.port_status, a.frame) == (b.port_status, b.frame)
        if a.state == "missing":
            assert (a.port_status, a.frame) == (b.port_status, b.frame)


def test_tx_reference_layout():
    text = b"020A+05000+05000-05000+05000+001025+000000-150050+01200000000310000004D\n0BMISSING000000310000004D\n0001"
    got = parse_tx(text)
    a, b = got.tools
    assert a.quaternion == (0.5, 0.5, -0.5, 0.5)
    assert a.translation == (10.25, 0.0, -1500.5)
    assert a.error == 0.12 and a.port_status == 0x31 and a.frame == 0x4D
    assert b.state == "missing" and b.frame == 0x4D
    assert got.system_status == 1
    assert parse_tx(b"010ADISABLED\n0000").tools[0].state == "disabled"
    assert parse_tx(b"010AUNOCCUPIED\n0000").tools[0].state == "unoccupied"


@given(st.binary(max_size=200))
def test_parsers_raise_only_protocol_error_on_random_bytes(data):
    for parse in (parse_bx, parse_tx, parse_phsr):
        caught = None
        try:
            parse(data)
        except ProtocolError as err:
            caught = err
        assert caught is None or caught.raw == data


@given(st.binary(min_size=1, max_size=120))
def test_bx_body_mutations_raise_only_protocol_error(noise):
    frame = encode_bx(
        TrackingReply((ToolRecord(10, "ok", (1, 0, 0, 0), (0, 0, 0), 0.1, 0x31, 5),), 0)
    )
    body = bytearray(frame[6:-2])
    for i, b in enumerate(noise):
        body[(i * 7) % len(body)] ^= b
    for opts in (0x0801, 0x1801, 0x0000):
        with contextlib.suppress(ProtocolError):
            parse_bx(bytes(body), opts)


def test_phsr():
    assert parse_phsr(b"00") == []
    assert parse_phsr(b"020A0310B001") == [(0x0A, 0x031), (0x0B, 0x001)]
    with pytest.raises(ProtocolError):
        parse_phsr(b"020A031")
    with pytest.raises(ProtocolError):
        parse_phsr(b"010AXYZ")


def test_freeze_tag():
    assert freeze_tag("a\nFreeze Tag: Polaris Vega 008\nb") == "Polaris Vega 008"
    assert freeze_tag("no tag") == ""


def test_error_codes_carry_code_and_meaning():
    err = error_from_reply(b"ERROR04", "INIT:")
    assert isinstance(err, ProtocolError) and isinstance(err, OSError)
    assert err.code == "04" and err.raw == b"ERROR04"
    assert ERROR_CODES["04"] in str(err) and "'INIT:'" in str(err)
    assert "does not list" in str(error_from_reply(b"ERROR77"))
    assert warning_from_reply(b"WARNING01").code == "01"
    assert warning_from_reply(b"OKAY") is None


def test_check_options():
    assert check_options(0x1801, binary=True) == 0x1801
    with pytest.raises(ValueError, match=r"6145 \(0x1801\) is not supported for TX"):
        check_options(0x1801, binary=False)
    with pytest.raises(ValueError, match="not supported"):
        check_options(0x0004, binary=True)


# ------------------------------------------------------------- the reader
def read_all(chunks):
    bad = []
    reader = ReplyReader(on_corrupt=lambda raw, why: bad.append(raw))
    got = []
    for chunk in chunks:
        got += reader.feed(chunk)
    got += reader.finish()
    return got, bad


def chunked(data, cuts):
    points = sorted({c % (len(data) + 1) for c in cuts})
    bounds = [0, *points, len(data)]
    return [data[a:b] for a, b in itertools.pairwise(bounds)]


def payload_of(wire: bytes) -> bytes:
    return wire[6:-2] if wire[:2] == b"\xc4\xa5" else wire[:-5]


@given(st.lists(replies, max_size=6), st.lists(st.integers(0, 2000), max_size=8))
def test_reader_finds_every_reply_in_any_chunking(wires, cuts):
    data = b"".join(wires)
    got, bad = read_all(chunked(data, cuts))
    assert [r.payload for r in got] == [payload_of(w) for w in wires]
    assert bad == []


@given(
    st.binary(max_size=80),
    st.lists(replies, min_size=1, max_size=4),
    st.lists(st.integers(0, 2000), max_size=5),
)
def test_no_valid_reply_after_garbage_is_lost(garbage, wires, cuts):
    data = garbage + b"".join(wires)
    got, bad = read_all(chunked(data, cuts))
    # The good replies come last and in order; garbage never hides them.
    tail = [r.payload for r in got[len(got) - len(wires) :]]
    assert tail == [payload_of(w) for w in wires]
    assert sum(map(len, bad)) <= len(garbage)


@given(st.lists(replies, min_size=2, max_size=5), st.data())
def test_a_corrupt_reply_costs_only_itself(wires, data):
    i = data.draw(st.integers(0, len(wires) - 1))
    j = data.draw(st.integers(0, len(wires[i]) - 1))
    flip = data.draw(st.integers(1, 255))
    broken = bytearray(wires[i])
    broken[j] ^= flip
    stream = b"".join(wires[:i]) + bytes(broken) + b"".join(wires[i + 1 :])
    got, _bad = read_all([stream])
    want = [payload_of(w) for k, w in enumerate(wires) if k != i]
    have = [r.payload for r in got]
    # every other reply survives, in order (the broken one may, rarely,
    # still read as a different good reply: allow extras, never losses)
    it = iter(have)
    assert all(any(w == h for h in it) for w in want)


@given(st.binary(max_size=400))
def test_reader_on_random_bytes_never_raises(data):
    reader = ReplyReader()
    for i in range(0, len(data), 37):
        reader.feed(data[i : i + 37])
    reader.finish()
    assert reader.pending == 0


def test_reader_reports_garbage_runs():
    bad = []
    reader = ReplyReader(on_corrupt=lambda raw, why: bad.append((raw, why)))
    out = reader.feed(b"\x00\xffjunk" + ascii_reply(b"OKAY") + b"OKAY0000\r")
    assert [r.payload for r in out] == [b"OKAY"]
    assert [raw for raw, _ in bad] == [b"\x00\xffjunk", b"OKAY0000\r"]
    assert "junk" in bad[0][1] and "CRC" in bad[1][1]
    assert reader.faults == {"bad_crc": 1, "truncated": 0, "junk": 1}
    reader.feed(b"OKA")
    reader.finish()
    assert reader.last_fault == "truncated" and reader.corrupt == 3


def test_junk_that_leaves_the_crc_at_zero_is_not_taken_for_the_reply():
    # crc16(b"A00D") == 0, so b"A00D" + a reply checks as well as the reply.
    assert crc16(b"A00D") == 0
    data = b"A00D" + ascii_reply(b"OKAY")
    assert [r.payload for r in ReplyReader().feed(data)] == [b"A00DOKAY"]  # no shape
    bad = []
    reader = ReplyReader(
        on_corrupt=lambda raw, why: bad.append(raw), expect=lambda p: p == b"OKAY"
    )
    assert [r.payload for r in reader.feed(data)] == [b"OKAY"]
    assert bad == [b"A00D"] and reader.corrupt == 1
    # Without a start of the awaited shape, the latest start that checks wins.
    reader = ReplyReader(expect=lambda p: False)
    assert [r.payload for r in reader.feed(data)] == [b"OKAY"]


def test_bx_strays_with_a_signalling_nan_raise_no_warning():
    rec = ToolRecord(10, "ok", (1.0, 0.0, 0.0, 0.0), (1.0, 2.0, 3.0), 0.1, 0x31, 7)
    frame = bytearray(encode_bx(TrackingReply((rec,), 0, np.zeros((1, 3))), 0x1801))
    body = bytearray(frame[6:-2])
    body[-14:-10] = b"\x01\x00\xa0\x7f"  # float32 signalling NaN as a stray's x
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        reply = parse_bx(bytes(body), 0x1801)
    assert np.isnan(reply.strays[0, 0])
