"""NDI Combined API framing and codecs: commands, the reply stream, BX and TX.

Everything here is pure (bytes in, values out) so the driver and the
emulator share it and it can be tested alone. Parsers raise only
:class:`~handtool.exceptions.ProtocolError` on malformed input.
"""

from __future__ import annotations

import math
import re
import struct
from collections.abc import Iterable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from ...exceptions import ProtocolError
from ._crc import crc16, crc16_hex
from ._reader import Reply, ReplyReader

__all__ = [
    "BX_START",
    "COMM_CODES",
    "OPT_OUT_OF_VOLUME",
    "OPT_PASSIVE_STRAYS",
    "OPT_TRANSFORMS",
    "Reply",
    "ReplyReader",
    "ToolRecord",
    "TrackingReply",
    "encode_bx",
    "encode_command",
    "encode_tx",
    "freeze_tag",
    "parse_bx",
    "parse_phsr",
    "parse_tx",
]

#: Baud rate -> its digit in ``COMM:<baud><data><parity><stop><handshake>``.
COMM_CODES = {9600: "0", 14400: "1", 19200: "2", 38400: "3", 57600: "4", 115200: "5"}
COMM_CODES |= {921600: "6", 1228739: "7", 230400: "A"}
#: First two bytes of a binary (BX) reply: 0xA5C4 little-endian.
BX_START = b"\xc4\xa5"
#: Reply options of TX/BX handled here.
OPT_TRANSFORMS = 0x0001
OPT_OUT_OF_VOLUME = 0x0800
OPT_PASSIVE_STRAYS = 0x1000
#: Port status bits (PHSR, and each tool's entry of a TX/BX reply).
OCCUPIED, INITIALISED, ENABLED = 0x01, 0x10, 0x20
_SUPPORTED_OPTIONS = OPT_TRANSFORMS | OPT_OUT_OF_VOLUME | OPT_PASSIVE_STRAYS

_STATE_OF_BYTE = {0x01: "ok", 0x02: "missing", 0x04: "disabled"}
_BYTE_OF_STATE = {"ok": 0x01, "missing": 0x02, "disabled": 0x04}
_TX_POSE = re.compile(
    r"([+-]\d{5})([+-]\d{5})([+-]\d{5})([+-]\d{5})"
    r"([+-]\d{6})([+-]\d{6})([+-]\d{6})([+-]\d{5})"
    r"([0-9A-Fa-f]{8})([0-9A-Fa-f]{8})"
)
_TX_MISSING = re.compile(r"MISSING([0-9A-Fa-f]{8})([0-9A-Fa-f]{8})")
_TX_DISABLED = re.compile(r"DISABLED(?:([0-9A-Fa-f]{8})([0-9A-Fa-f]{8}))?")
_HEX = re.compile(r"[0-9A-Fa-f]+")
_BX_POSE = struct.Struct("<8fII")
_BX_MISSING = struct.Struct("<II")
_NAN4 = (math.nan,) * 4
_NAN3 = (math.nan,) * 3


def encode_command(name: str, params: str = "", *, crc: bool = True) -> bytes:
    """A command as bytes on the wire.

    Parameters
    ----------
    name : str
        Command name, e.g. ``"TX"``.
    params : str, default=""
        Parameters after the name.
    crc : bool, default=True
        ``NAME:params<CRC>\\r`` (True) or ``NAME params\\r`` without CRC.

    Examples
    --------
    >>> encode_command("TX", "0801")
    b'TX:0801C19B\\r'
    >>> encode_command("INIT")
    b'INIT:E3A5\\r'
    >>> encode_command("PENA", "0AD", crc=False)
    b'PENA 0AD\\r'
    """
    if crc:
        text = f"{name}:{params}".encode("ascii")
        return text + crc16_hex(text) + b"\r"
    line = f"{name} {params}" if params else name
    return line.encode("ascii") + b"\r"


class ToolRecord(NamedTuple):
    """One port handle in a TX or BX reply (a named tuple: cheap to build).

    Attributes
    ----------
    handle : int
    state : {"ok", "missing", "disabled", "unoccupied"}
    quaternion : tuple of 4 float
        (w, x, y, z), scalar first; NaN unless ``state == "ok"``.
    translation : tuple of 3 float
        Millimetres; NaN unless ``state == "ok"``.
    error : float
        RMS fit error in mm; NaN unless ``state == "ok"``.
    port_status : int
        The 32-bit port status (0 when the reply has none).
    frame : int
        The camera frame number, -1 when the reply has none.
    """

    handle: int
    state: str
    quaternion: tuple[float, float, float, float] = _NAN4
    translation: tuple[float, float, float] = _NAN3
    error: float = math.nan
    port_status: int = 0
    frame: int = -1


@dataclass(frozen=True, slots=True)
class TrackingReply:
    """A parsed TX or BX reply.

    Attributes
    ----------
    tools : tuple of ToolRecord
    system_status : int
    strays : ndarray of shape (n, 3) or None
        Passive stray markers in mm (BX with option 0x1000).
    """

    tools: tuple[ToolRecord, ...]
    system_status: int
    strays: NDArray[np.float64] | None = None


def check_options(options: int, *, binary: bool) -> int:
    """Validate a TX/BX reply option word; return it.

    Raises
    ------
    ValueError
        For bits this codec does not decode.
    """
    allowed = _SUPPORTED_OPTIONS if binary else OPT_TRANSFORMS | OPT_OUT_OF_VOLUME
    if (
        not isinstance(options, int)
        or options < 0
        or options & ~allowed
        or options > 0xFFFF
    ):
        raise ValueError(
            f"reply_options={options!r}"
            f"{f' ({options:#06x})' if isinstance(options, int) else ''} is not supported "
            f"for {'BX' if binary else 'TX'}; "
            f"use a combination of {allowed:#06x} (0x0001 transforms, 0x0800 out-of-volume"
            f"{', 0x1000 passive strays' if binary else ''}), e.g. 0x0801."
        )
    return options


def parse_bx(body: bytes, options: int = 0x0801) -> TrackingReply:
    """Decode the body of a BX reply (CRC already checked).

    Parameters
    ----------
    body : bytes
        The ``N`` body bytes between the header and the body CRC.
    options : int, default=0x0801
        The reply options the BX command asked for.

    Raises
    ------
    ProtocolError
        If the body does not have the layout the options imply.

    Examples
    --------
    >>> rec = ToolRecord(10, "ok", (1.0, 0.0, 0.0, 0.0), (1.0, 2.0, -3.0), 0.1, 0x31, 42)
    >>> frame = encode_bx(TrackingReply((rec, ToolRecord(11, "missing", port_status=0x31, frame=42)), 0))
    >>> reply = parse_bx(frame[6:-2])
    >>> [(t.handle, t.state, t.frame) for t in reply.tools]
    [(10, 'ok', 42), (11, 'missing', 42)]
    >>> reply.tools[0].translation
    (1.0, 2.0, -3.0)
    """
    n = len(body)
    if n < 3:
        raise ProtocolError(
            f"BX body of {n} bytes is too short (needs at least 3).", raw=body
        )
    count = body[0]
    off = 1
    tools = []
    transforms = options & OPT_TRANSFORMS
    try:
        for _ in range(count):
            handle, status = body[off], body[off + 1]
            off += 2
            state = _STATE_OF_BYTE.get(status)
            if state is None:
                raise ProtocolError(
                    f"BX handle {handle:02X} has status byte {status:#04x}; expected "
                    "0x01 (valid), 0x02 (missing) or 0x04 (disabled).",
                    raw=body,
                )
            if state == "disabled" or not transforms:
                tools.append(ToolRecord(handle, state))
            elif state == "ok":
                if off + 40 > n:
                    raise IndexError
                q0, qx, qy, qz, tx, ty, tz, err, port, frame = _BX_POSE.unpack_from(
                    body, off
                )
                off += 40
                tools.append(
                    ToolRecord(
                        handle, "ok", (q0, qx, qy, qz), (tx, ty, tz), err, port, frame
                    )
                )
            else:
                if off + 8 > n:
                    raise IndexError
                port, frame = _BX_MISSING.unpack_from(body, off)
                off += 8
                tools.append(
                    ToolRecord(handle, "missing", port_status=port, frame=frame)
                )
        strays = None
        if options & OPT_PASSIVE_STRAYS:
            m = body[off]
            off += 1 + (m + 7) // 8
            if off + 12 * m > n:
                raise IndexError
            # (errstate: a signalling NaN among the floats raises the CPU's
            # invalid flag in the cast, which numpy turns into a warning)
            with np.errstate(invalid="ignore"):
                strays = (
                    np.frombuffer(body, dtype="<f4", count=3 * m, offset=off)
                    .reshape(m, 3)
                    .astype(float)
                )
            off += 12 * m
        if off + 2 > n:
            raise IndexError
        system = body[off] | body[off + 1] << 8
        off += 2
    except IndexError:
        raise ProtocolError(
            f"BX body of {n} bytes ends early for {count} handles with options {options:#06x}.",
            raw=body,
        ) from None
    if off != n:
        raise ProtocolError(
            f"BX body has {n - off} bytes left over after {count} handles "
            f"with options {options:#06x}.",
            raw=body,
        )
    return TrackingReply(tuple(tools), system, strays)


def encode_bx(reply: TrackingReply, options: int = 0x0801) -> bytes:
    """A whole BX frame (header, body, CRCs) for a reply (for emulators).

    ``NaN`` values are sent as they are (float32 NaN).
    """
    body = bytearray([len(reply.tools)])
    for t in reply.tools:
        body += bytes(
            (
                t.handle,
                _BYTE_OF_STATE[t.state if t.state != "unoccupied" else "disabled"],
            )
        )
        if (
            t.state == "disabled"
            or t.state == "unoccupied"
            or not options & OPT_TRANSFORMS
        ):
            continue
        if t.state == "ok":
            body += _BX_POSE.pack(
                *t.quaternion, *t.translation, t.error, t.port_status, t.frame
            )
        else:
            body += _BX_MISSING.pack(t.port_status, t.frame)
    if options & OPT_PASSIVE_STRAYS:
        strays = (
            np.zeros((0, 3))
            if reply.strays is None
            else np.asarray(reply.strays, float)
        )
        m = len(strays)
        body.append(m)
        body += bytes((m + 7) // 8)
        body += strays.astype("<f4").tobytes()
    body += struct.pack("<H", reply.system_status & 0xFFFF)
    head = BX_START + struct.pack("<H", len(body))
    return (
        head
        + struct.pack("<H", crc16(head))
        + bytes(body)
        + struct.pack("<H", crc16(body))
    )


def parse_tx(payload: bytes, options: int = 0x0801) -> TrackingReply:
    """Decode a TX reply (text before the CRC).

    Raises
    ------
    ProtocolError
        If the text does not follow the TX layout.

    Examples
    --------
    >>> rec = ToolRecord(10, "ok", (0.5, 0.5, -0.5, 0.5), (10.25, 0.0, -1500.5), 0.12, 0x31, 77)
    >>> text = encode_tx(TrackingReply((rec, ToolRecord(11, "disabled")), 0))
    >>> text[:24]
    b'020A+05000+05000-05000+0'
    >>> reply = parse_tx(text)
    >>> reply.tools[0].translation, reply.tools[0].frame, reply.tools[1].state
    ((10.25, 0.0, -1500.5), 77, 'disabled')
    """
    try:
        text = payload.decode("ascii")
    except UnicodeDecodeError:
        raise ProtocolError("TX reply is not ASCII text.", raw=payload) from None
    head = text[:2]
    if not _HEX.fullmatch(head):
        raise ProtocolError(
            f"TX reply starts with {head!r}, not a 2-hex handle count.", raw=payload
        )
    count = int(head, 16)
    lines = text[2:].split("\n")
    if len(lines) != count + 1:
        raise ProtocolError(
            f"TX reply announces {count} handles but has {len(lines) - 1} records.",
            raw=payload,
        )
    tools = []
    for line in lines[:count]:
        hh, rest = line[:2], line[2:]
        if len(hh) != 2 or not _HEX.fullmatch(hh):
            raise ProtocolError(
                f"TX record {line!r} does not start with a 2-hex handle.", raw=payload
            )
        handle = int(hh, 16)
        if m := _TX_POSE.fullmatch(rest):
            g = m.groups()
            tools.append(
                ToolRecord(
                    handle,
                    "ok",
                    (
                        int(g[0]) / 1e4,
                        int(g[1]) / 1e4,
                        int(g[2]) / 1e4,
                        int(g[3]) / 1e4,
                    ),
                    (int(g[4]) / 100, int(g[5]) / 100, int(g[6]) / 100),
                    int(g[7]) / 1e4,
                    int(g[8], 16),
                    int(g[9], 16),
                )
            )
        elif m := _TX_MISSING.fullmatch(rest):
            tools.append(
                ToolRecord(
                    handle, "missing", port_status=int(m[1], 16), frame=int(m[2], 16)
                )
            )
        elif m := _TX_DISABLED.fullmatch(rest):
            port, frame = (int(m[1], 16), int(m[2], 16)) if m[1] else (0, -1)
            tools.append(ToolRecord(handle, "disabled", port_status=port, frame=frame))
        elif rest == "UNOCCUPIED":
            tools.append(ToolRecord(handle, "unoccupied"))
        else:
            raise ProtocolError(
                f"TX record {line!r} is not a transform, MISSING or DISABLED.",
                raw=payload,
            )
    system = lines[count]
    if len(system) != 4 or not _HEX.fullmatch(system):
        raise ProtocolError(
            f"TX reply ends with {system!r}, not a 4-hex system status.", raw=payload
        )
    return TrackingReply(tuple(tools), int(system, 16))


def _fixed(value: float, scale: float, digits: int) -> str:
    limit = 10**digits - 1
    v = 0 if not math.isfinite(value) else max(-limit, min(limit, round(value / scale)))
    return f"{'-' if v < 0 else '+'}{abs(v):0{digits}d}"


def encode_tx(reply: TrackingReply, options: int = 0x0801) -> bytes:
    """The text of a TX reply, without CRC (for emulators).

    Values are rounded to the wire resolution (1e-4 for quaternion and
    error, 0.01 mm for translation) and clipped to what the digits hold.
    """
    parts = [f"{len(reply.tools):02X}"]
    for t in reply.tools:
        if t.state == "ok":
            q = "".join(_fixed(v, 1e-4, 5) for v in t.quaternion)
            x = "".join(_fixed(v, 0.01, 6) for v in t.translation)
            parts.append(
                f"{t.handle:02X}{q}{x}{_fixed(t.error, 1e-4, 5)}{t.port_status:08X}{t.frame:08X}\n"
            )
        elif t.state == "missing":
            parts.append(f"{t.handle:02X}MISSING{t.port_status:08X}{t.frame:08X}\n")
        elif t.state == "unoccupied":
            parts.append(f"{t.handle:02X}UNOCCUPIED\n")
        else:
            parts.append(f"{t.handle:02X}DISABLED\n")
    parts.append(f"{reply.system_status & 0xFFFF:04X}")
    return "".join(parts).encode("ascii")


def parse_phsr(payload: bytes) -> list[tuple[int, int]]:
    """Decode a PHSR reply: ``[(handle, status), ...]``.

    Raises
    ------
    ProtocolError
        If the reply is not a 2-hex count and that many 5-hex entries.

    Examples
    --------
    >>> parse_phsr(b"020A0310B001")
    [(10, 49), (11, 1)]
    """
    text = payload.decode("ascii", "replace")
    if (
        len(text) < 2
        or not _HEX.fullmatch(text[:2])
        or len(text) != 2 + 5 * int(text[:2], 16)
    ):
        raise ProtocolError(
            f"PHSR reply {text!r} is not a count and 5 hex digits per handle.",
            raw=payload,
        )
    if len(text) > 2 and not _HEX.fullmatch(text[2:]):
        raise ProtocolError(f"PHSR reply {text!r} has non-hex characters.", raw=payload)
    return [
        (int(text[i : i + 2], 16), int(text[i + 2 : i + 5], 16))
        for i in range(2, len(text), 5)
    ]


def freeze_tag(version_text: str) -> str:
    """The firmware name from a ``VER`` reply's ``Freeze Tag:`` line, or ``""``.

    Examples
    --------
    >>> freeze_tag("Polaris Spectra Control Firmware\\nFreeze Tag: Polaris Spectra Rev 007\\n")
    'Polaris Spectra Rev 007'
    """
    for line in version_text.splitlines():
        if line.startswith("Freeze Tag:"):
            return line.split(":", 1)[1].strip()
    return ""


def hex_chunks(rom: bytes, size: int = 64) -> Iterable[tuple[int, str]]:
    """``(address, 128 hex chars)`` chunks of a ROM image for PVWR, zero-padded."""
    padded = bytes(rom) + bytes(-len(rom) % size)
    for addr in range(0, len(padded), size):
        yield addr, padded[addr : addr + size].hex().upper()
