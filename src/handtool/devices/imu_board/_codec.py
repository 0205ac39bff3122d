"""Line codecs of the glove board: the legacy dialect and protocol v1.

Both dialects are one JSON object per line, so one line splitter serves
both and the dialect is recognised per line from its first key:

- **v1** (ours, see ``docs/guide/board-protocol.md``)::

      {"v":1,"seq":41,"t":410000,"q":[w0,x0,y0,z0,...],"cal":[b0,...],
       "hx":[n,counts,t_hx]}*1A2B3C4D

  ``q`` holds the BNO055's raw Q14 int16 quaternions, w first; ``cal`` the
  raw CALIB_STAT byte of each sensor; ``hx`` the HX711 sample counter,
  counts and the board time of that sample (``null`` before the first);
  ``*`` and 8 hex digits close the line with the CRC-32 of the bytes from
  ``{`` to ``}``.
- **legacy** (the original firmware)::

      {"SC":[counts],"S0":[x,y,z,w],...,"S11":[x,y,z,w]}
      {"C8":[sys,gyro,accel,mag]}

  quaternions scaled by 10000, scalar LAST; calibration on lines of its own.

The decoder checks every value's type and range and raises
:class:`~handtool.exceptions.ProtocolError` (with the line's bytes) on
anything else; it never guesses.
"""

from __future__ import annotations

import json
import re
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from ...exceptions import ProtocolError

__all__ = [
    "HX711_MAX",
    "HX711_MIN",
    "LEGACY_MISSING",
    "LEGACY_SCALE",
    "MAX_LINE_BYTES",
    "PROTOCOL_VERSION",
    "Q14_SCALE",
    "DecodedLine",
    "decode_line",
    "encode_legacy_calibration",
    "encode_legacy_frame",
    "encode_v1_frame",
    "encode_v1_info",
    "line_crc",
]

#: The version of our protocol this module speaks.
PROTOCOL_VERSION = 1
#: BNO055 quaternion unit: 1.0 = 2**14 LSB.
Q14_SCALE = 16384.0
#: The legacy firmware's quaternion scale.
LEGACY_SCALE = 10000.0
#: What the legacy firmware sends for a sensor it could not read (x, y, z, w).
LEGACY_MISSING = (0, 0, 0, 10000)
#: Longest line the spec allows, terminator included.
MAX_LINE_BYTES = 1024

_U32 = 0xFFFFFFFF
_U64 = 0xFFFFFFFFFFFFFFFF
#: The HX711's range in raw counts (24-bit two's complement; it saturates there).
HX711_MIN, HX711_MAX = -(1 << 23), (1 << 23) - 1
_HX_MIN, _HX_MAX = HX711_MIN, HX711_MAX
_INT = {int}
_HEX8 = re.compile(rb"[0-9A-Fa-f]{8}")
_LEGACY_KEYS = {"SC", *(f"S{i}" for i in range(64)), *(f"C{i}" for i in range(64))}


def _reject_float(text: str) -> Any:
    raise ValueError(f"non-integer number {text}")


def _reject_constant(text: str) -> Any:
    raise ValueError(f"non-finite number {text}")


_decoder = json.JSONDecoder(parse_float=_reject_float, parse_constant=_reject_constant)
_decode_json = _decoder.decode
_decode_info = json.JSONDecoder(parse_constant=_reject_constant).decode


@dataclass(slots=True)
class DecodedLine:
    """One decoded board line, values as sent (integers, not yet scaled).

    Parameters
    ----------
    kind : {"frame", "calibration", "info"}
        A sensor frame, a legacy calibration line, or a v1 info line.
    dialect : {"v1", "legacy"}
    q : list of int
        Frames: ``4 * n_sensors`` quaternion components, **w first** (the
        legacy x, y, z, w order is already turned round), in the dialect's
        scale (:data:`Q14_SCALE` or :data:`LEGACY_SCALE`).
    seq : int, default=-1
        The v1 sequence number (uint32); -1 for legacy.
    time_us : int, default=-1
        The v1 board clock in microseconds; -1 for legacy (it has no clock).
    cal : list of int or None, default=None
        The v1 raw CALIB_STAT byte per sensor.
    hx : tuple of (counter, counts, time_us) or None, default=None
        The HX711 sample; ``None`` when a v1 board has none yet; legacy
        frames give ``(-1, counts, -1)``.
    missing : list of int, default=[]
        Legacy: sensors that sent the missing pattern ``[0,0,0,10000]``
        (their ``q`` is zeros here).
    bad_entries : list of int, default=[]
        Sensors whose entry is absent from the line or malformed (wrong
        length, a non-integer, a component outside int16); their ``q`` is
        zeros (not valid), the rest of the line is kept. Legacy ``"SC"``
        absent or malformed: ``hx`` is ``None`` (the last sample is held).
    calibration : dict of int to tuple, default={}
        Legacy calibration lines: sensor -> (sys, gyro, accel, mag).
    info : dict, default={}
        v1 info lines: what the board says about itself.
    """

    kind: str
    dialect: str
    q: list[int] = field(default_factory=list)
    seq: int = -1
    time_us: int = -1
    cal: list[int] | None = None
    hx: tuple[int, int, int] | None = None
    missing: list[int] = field(default_factory=list)
    bad_entries: list[int] = field(default_factory=list)
    calibration: dict[int, tuple[int, int, int, int]] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)


def line_crc(body: bytes) -> str:
    """The v1 checksum of a line body: CRC-32 (zlib/IEEE 802.3) as 8 hex digits.

    Parameters
    ----------
    body : bytes
        The JSON object, from ``{`` to ``}`` inclusive.

    Returns
    -------
    crc : str
        Upper-case hexadecimal, zero padded.

    Examples
    --------
    The standard check value of CRC-32/ISO-HDLC:

    >>> line_crc(b"123456789")
    'CBF43926'
    >>> line_crc(b'{"v":1}')
    '84DBE73D'
    """
    return f"{zlib.crc32(body) & _U32:08X}"


def _dumps(obj: Mapping[str, Any]) -> bytes:
    return json.dumps(obj, separators=(",", ":")).encode("ascii")


def _seal(body: bytes) -> bytes:
    return body + b"*" + line_crc(body).encode("ascii") + b"\r\n"


def encode_v1_frame(
    *,
    seq: int,
    time_us: int,
    q: Sequence[int],
    cal: Sequence[int],
    hx: tuple[int, int, int] | None,
) -> bytes:
    """Encode one v1 frame line, terminator included.

    Parameters
    ----------
    seq : int
        Sequence number, taken modulo 2**32.
    time_us : int
        Board clock in microseconds since boot (uint64).
    q : sequence of int
        Raw Q14 quaternion components, **w first**, 4 per sensor; a sensor
        that could not be read sends ``0, 0, 0, 0``.
    cal : sequence of int
        The raw CALIB_STAT byte (0-255) of each sensor.
    hx : tuple of int or None
        ``(counter, counts, time_us)`` of the latest HX711 sample (the
        counter taken modulo 2**32), or ``None`` before the first one.

    Returns
    -------
    line : bytes

    Examples
    --------
    >>> line = encode_v1_frame(seq=7, time_us=70000, q=[16384, 0, 0, 0],
    ...                        cal=[255], hx=(3, -1200, 69000))
    >>> line
    b'{"v":1,"seq":7,"t":70000,"q":[16384,0,0,0],"cal":[255],"hx":[3,-1200,69000]}*...\\r\\n'
    >>> decode_line(line, n_sensors=1).seq
    7
    """
    hx_text = (
        b"null" if hx is None else b"[%d,%d,%d]" % (int(hx[0]) & _U32, hx[1], hx[2])
    )
    body = b'{"v":1,"seq":%d,"t":%d,"q":[%s],"cal":[%s],"hx":%s}' % (
        int(seq) & _U32,
        int(time_us),
        ",".join(map(str, map(int, q))).encode(),
        ",".join(map(str, map(int, cal))).encode(),
        hx_text,
    )
    return _seal(body)


def encode_v1_info(info: Mapping[str, Any]) -> bytes:
    """Encode a v1 info line (the board describing itself).

    Parameters
    ----------
    info : mapping
        JSON-serialisable description: ``fw``, ``n``, ``rate_hz``...

    Returns
    -------
    line : bytes

    Examples
    --------
    >>> decode_line(encode_v1_info({"fw": "demo 1.0", "n": 12})).info["fw"]
    'demo 1.0'
    """
    return _seal(_dumps({"v": PROTOCOL_VERSION, "info": dict(info)}))


def encode_legacy_frame(counts: int, q_xyzw: Sequence[Sequence[int]]) -> bytes:
    """Encode one frame line of the original firmware, terminator included.

    Parameters
    ----------
    counts : int
        Raw HX711 counts.
    q_xyzw : sequence of (x, y, z, w) int
        Per sensor, scaled by 10000, **scalar last** (the legacy order); a
        missing sensor is :data:`LEGACY_MISSING`.

    Returns
    -------
    line : bytes

    Examples
    --------
    >>> encode_legacy_frame(1200, [(0, 0, 0, 10000), (0, 0, 7071, 7071)])
    b'{"SC":[1200],"S0":[0,0,0,10000],"S1":[0,0,7071,7071]}\\r\\n'
    """
    parts = [b'{"SC":[%d]' % int(counts)]
    for i, s in enumerate(q_xyzw):
        x, y, z, w = (int(v) for v in s)
        parts.append(b'"S%d":[%d,%d,%d,%d]' % (i, x, y, z, w))
    return b",".join(parts) + b"}\r\n"


def encode_legacy_calibration(sensor: int, levels: Sequence[int]) -> bytes:
    """Encode a legacy calibration line ``{"C<i>":[sys,gyro,accel,mag]}``.

    Examples
    --------
    >>> encode_legacy_calibration(8, (3, 3, 2, 1))
    b'{"C8":[3,3,2,1]}\\r\\n'
    """
    s, g, a, m = (int(v) for v in levels)
    return b'{"C%d":[%d,%d,%d,%d]}\r\n' % (int(sensor), s, g, a, m)


# ----------------------------------------------------------------- decoding
def _ints(value: Any, n: int, what: str, lo: int, hi: int, raw: bytes) -> list[int]:
    if type(value) is not list or len(value) != n:
        got = f"{len(value)} values" if type(value) is list else type(value).__name__
        raise ProtocolError(
            f"{what} must be a list of {n} integers, got {got}", raw=raw
        )
    if set(map(type, value)) - _INT:
        raise ProtocolError(f"{what} must hold integers only", raw=raw)
    if n and (min(value) < lo or max(value) > hi):
        raise ProtocolError(f"{what} has a value outside [{lo}, {hi}]", raw=raw)
    return value


def _uint(value: Any, what: str, hi: int, raw: bytes) -> int:
    if type(value) is not int or not 0 <= value <= hi:
        raise ProtocolError(
            f"{what} must be an integer in [0, {hi}], got {value!r}", raw=raw
        )
    return value


def _loads(text: bytes, raw: bytes, *, strict: bool = True) -> dict[str, Any]:
    try:
        obj = (_decode_json if strict else _decode_info)(text.decode("ascii"))
    except UnicodeDecodeError as err:
        raise ProtocolError(f"non-ASCII byte at {err.start}", raw=raw) from None
    except ValueError as err:  # JSONDecodeError, or a float/NaN we refused
        raise ProtocolError(f"not a JSON object ({err})", raw=raw) from None
    if type(obj) is not dict:
        raise ProtocolError("not a JSON object", raw=raw)
    return obj


def _decode_v1(line: bytes, n_sensors: int | None) -> DecodedLine:
    star = line.rfind(b"*")
    if star < 0 or len(line) - star != 9:
        raise ProtocolError(
            "v1 line lacks its '*XXXXXXXX' checksum (truncated?)", raw=line
        )
    body, crc = line[:star], line[star + 1 :]
    if _HEX8.fullmatch(crc) is None:
        raise ProtocolError(f"v1 checksum {crc!r} is not 8 hex digits", raw=line)
    if zlib.crc32(body) != int(crc, 16):
        raise ProtocolError("v1 checksum mismatch", raw=line)
    # Info lines may carry any JSON (rates as floats); frames integers only.
    obj = _loads(body, line, strict=not body.startswith(b'{"v":1,"info":'))
    version = obj.get("v")
    if version != PROTOCOL_VERSION:
        raise ProtocolError(
            f"protocol version {version!r} is not supported (this handtool speaks "
            f"version {PROTOCOL_VERSION}); upgrade handtool or the board firmware",
            raw=line,
        )
    if "info" in obj:
        info = obj["info"]
        if type(info) is not dict:
            raise ProtocolError("v1 'info' must be a JSON object", raw=line)
        return DecodedLine("info", "v1", info=info)
    try:
        seq, t, q, cal, hx = obj["seq"], obj["t"], obj["q"], obj["cal"], obj["hx"]
    except KeyError as err:
        raise ProtocolError(f"v1 frame lacks key {err.args[0]!r}", raw=line) from None
    if type(cal) is not list:
        raise ProtocolError("v1 'cal' must be a list of integers", raw=line)
    n = len(cal) if n_sensors is None else n_sensors
    if type(q) is list and (len(cal) != n or len(q) != 4 * n):
        # A board of another sensor count (its CRC says it sent this): which
        # sensor is which is unknown, so none is kept; the frame's number,
        # clock and HX711 sample still are.
        _ints(cal, len(cal), "v1 'cal'", 0, 255, line)
        _ints(q, len(q), "v1 'q'", -(1 << 63), (1 << 63) - 1, line)
        q, cal, bad = [0] * (4 * n), [0] * n, list(range(n))
    else:
        _ints(cal, n, "v1 'cal'", 0, 255, line)
        _ints(q, 4 * n, "v1 'q'", -(1 << 63), (1 << 63) - 1, line)
        # A sensor with a component outside int16 is lost alone (the line's
        # CRC says the board sent it so).
        bad = [
            i
            for i in range(n)
            if min(q[4 * i : 4 * i + 4]) < -32768 or max(q[4 * i : 4 * i + 4]) > 32767
        ]
    if bad:
        q = list(q)
        for i in bad:
            q[4 * i : 4 * i + 4] = (0, 0, 0, 0)
    if hx is not None:
        _ints(hx, 3, "v1 'hx'", -(1 << 63), _U64, line)
        if not _HX_MIN <= hx[1] <= _HX_MAX:
            raise ProtocolError(f"HX711 counts {hx[1]!r} outside 24 bits", raw=line)
        _uint(hx[0], "v1 HX711 counter", _U32, line)
        _uint(hx[2], "v1 HX711 time", _U64, line)
        hx = (hx[0], hx[1], hx[2])
    return DecodedLine(
        "frame",
        "v1",
        q=q,
        seq=_uint(seq, "v1 'seq'", _U32, line),
        time_us=_uint(t, "v1 't'", _U64, line),
        cal=cal,
        hx=hx,
        bad_entries=bad,
    )


def _decode_legacy(line: bytes, n_sensors: int | None) -> DecodedLine:
    obj = _loads(line, line)
    unknown = obj.keys() - _LEGACY_KEYS
    if unknown:
        raise ProtocolError(
            f"legacy line has unknown keys {sorted(unknown)!r}", raw=line
        )
    if "SC" not in obj and "S0" not in obj:
        calibration = {}
        for key, levels in obj.items():
            if key[0] != "C":
                raise ProtocolError(
                    f"legacy line mixes {key!r} into calibration", raw=line
                )
            sensor = int(key[1:])
            if n_sensors is not None and sensor >= n_sensors:
                raise ProtocolError(
                    f"calibration for sensor {sensor}, board has {n_sensors}", raw=line
                )
            sys_, gyro, accel, mag = _ints(levels, 4, f"legacy {key!r}", 0, 3, line)
            calibration[sensor] = (sys_, gyro, accel, mag)
        if not calibration:
            raise ProtocolError("empty legacy line", raw=line)
        return DecodedLine("calibration", "legacy", calibration=calibration)
    n = n_sensors
    if n is None:
        n = sum(1 for k in obj if k[0] == "S" and k != "SC")
    extra = sorted(set(obj) - {"SC", *(f"S{i}" for i in range(n))})
    if extra:
        raise ProtocolError(f"legacy frame has unexpected keys {extra!r}", raw=line)
    # A sensor entry that is absent or malformed (a loose cable on a firmware
    # that skips the sensor, a corrupted digit) costs that sensor, not the frame.
    q: list[int] = []
    missing: list[int] = []
    bad: list[int] = []
    for i in range(n):
        key = f"S{i}"
        try:
            x, y, z, w = _ints(obj[key], 4, f"legacy {key!r}", -32768, 32767, line)
        except (KeyError, ProtocolError):
            bad.append(i)
            q += (0, 0, 0, 0)
            continue
        if x == 0 and y == 0 and z == 0 and w == 10000:
            missing.append(i)
            q += (0, 0, 0, 0)
        else:
            q += (w, x, y, z)
    try:
        (counts,) = _ints(obj["SC"], 1, "legacy 'SC'", _HX_MIN, _HX_MAX, line)
        hx: tuple[int, int, int] | None = (-1, counts, -1)
    except (KeyError, ProtocolError):
        hx = None
    if len(bad) == n and hx is None:
        raise ProtocolError("legacy frame line has no usable entry", raw=line)
    return DecodedLine("frame", "legacy", q=q, hx=hx, missing=missing, bad_entries=bad)


def decode_line(line: bytes, *, n_sensors: int | None = 12) -> DecodedLine:
    """Decode one board line of either dialect.

    Parameters
    ----------
    line : bytes
        One line; surrounding whitespace (the ``\\r\\n`` terminator) is ignored.
    n_sensors : int or None, default=12
        Sensors the board must report; ``None`` accepts what the line has.

    Returns
    -------
    DecodedLine

    Raises
    ------
    ProtocolError
        On any line that is not a complete, well-formed line of a known
        dialect (truncated, bad checksum, wrong types or ranges, unknown
        version). ``err.raw`` holds the line.

    Examples
    --------
    >>> d = decode_line(b'{"SC":[5],"S0":[0,0,7071,7071]}', n_sensors=1)
    >>> d.dialect, d.q, d.hx
    ('legacy', [7071, 0, 0, 7071], (-1, 5, -1))
    >>> decode_line(b'{"SC":[5],"S0":[0,0,70')
    Traceback (most recent call last):
    ...
    handtool.exceptions.ProtocolError: not a JSON object (...)
    """
    line = line.strip()
    if line.startswith(b'{"v"'):
        return _decode_v1(line, n_sensors)
    if line.startswith(b"{"):
        return _decode_legacy(line, n_sensors)
    raise ProtocolError("not a board line (does not start with '{')", raw=line)
