"""Cutting the byte stream from an NDI device into replies, CRC checked."""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass

from ._crc import _T16, crc16

__all__ = ["MAX_ASCII_REPLY", "MAX_BX_BODY", "Reply", "ReplyReader"]

#: Longest BX body accepted (24 handles and 240 strays fit well inside).
MAX_BX_BODY = 8192
#: Longest ASCII reply searched for after garbage.
MAX_ASCII_REPLY = 4096
_NOT_TEXT = re.compile(rb"[^\t\n\x20-\x7e]")
_HEX4 = re.compile(rb"[0-9A-Fa-f]{4}")


@dataclass(frozen=True, slots=True)
class Reply:
    """One reply with a good CRC.

    Attributes
    ----------
    binary : bool
        A BX frame (``payload`` is its body) or ASCII (``payload`` is the
        text before the CRC).
    payload : bytes
    """

    binary: bool
    payload: bytes


class ReplyReader:
    """Cut a byte stream into replies, checking every CRC.

    Feed it bytes in any chunks; it returns every complete reply whose CRC
    checks. Anything else (bad CRC, truncation, garbage) is handed to
    ``on_corrupt`` with its bytes and never hides a good reply that follows.

    Junk in front of an ASCII reply can leave the CRC-16 register at 0 (about
    one run in 65536), so that junk plus reply checks as well as the reply
    alone. Among the starts whose CRC checks, the reader takes the earliest
    one whose payload has the shape :attr:`expect` accepts, else the latest
    one; the bytes before it are a junk run, reported and counted.

    Parameters
    ----------
    on_corrupt : callable, optional
        ``on_corrupt(raw: bytes, reason: str)`` for every run of bad bytes.
    expect : callable, optional
        ``expect(payload: bytes) -> bool``: whether an ASCII payload has the
        shape of the reply awaited (the driver sets it per command).

    Attributes
    ----------
    corrupt : int
        Runs of bad bytes, all kinds.
    faults : dict of str to int
        The runs by kind: ``"bad_crc"`` (a reply whose CRC does not check),
        ``"truncated"`` (a reply whose end never came), ``"junk"`` (bytes
        that are no reply).
    last_fault : str or None
        The kind of the latest run.

    Examples
    --------
    >>> r = ReplyReader()
    >>> r.feed(b"xxOKAYA8")
    []
    >>> [x.payload for x in r.feed(b"96\\rOKAY0000\\rERROR1EDCC3\\r")]
    [b'OKAY', b'ERROR1E']
    >>> r.corrupt
    2
    """

    def __init__(
        self,
        on_corrupt: Callable[[bytes, str], None] | None = None,
        *,
        expect: Callable[[bytes], object] | None = None,
    ) -> None:
        self._buf = bytearray()
        self._skip = 0
        self._on_corrupt = on_corrupt
        self.expect = expect
        self.corrupt = 0
        self.faults = {"bad_crc": 0, "truncated": 0, "junk": 0}
        self.last_fault: str | None = None

    @property
    def pending(self) -> int:
        """Bytes held while waiting for the rest of a reply."""
        return len(self._buf)

    def feed(self, data: bytes) -> list[Reply]:
        """Add bytes; return the replies they complete."""
        self._buf += data
        return self._scan(final=False)

    def finish(self) -> list[Reply]:
        """Give up waiting: settle the held bytes into replies and corrupt runs."""
        return self._scan(final=True)

    def _bad(self, raw: bytes | bytearray) -> None:
        self.corrupt += 1
        kind, reason = _fault_kind(raw)
        self.faults[kind] += 1
        self.last_fault = kind
        if self._on_corrupt is not None:
            self._on_corrupt(bytes(raw), reason)

    def _scan(self, *, final: bool) -> list[Reply]:
        buf = self._buf
        n = len(buf)
        out: list[Reply] = []
        pos = self._skip  # bytes before it are junk already judged
        junk = 0 if pos else -1
        while pos < n:
            if buf[pos] == 0xC4:
                end, body = _binary_at(buf, pos, n)
                if end > 0:
                    if junk >= 0:
                        self._bad(buf[junk:pos])
                        junk = -1
                    out.append(Reply(True, body))
                    pos = end
                    continue
                if end < -1:  # a whole frame whose header checks, body does not
                    if junk >= 0:
                        self._bad(buf[junk:pos])
                        junk = -1
                    self._bad(buf[pos:-end])
                    pos = -end
                    continue
                if end == 0 and not final:
                    break
            else:
                cr = buf.find(b"\r", pos)
                k = buf.find(b"\xc4", pos, cr if cr >= 0 else n)
                if k >= 0:  # a binary candidate comes first; judge it first
                    junk = pos if junk < 0 else junk
                    pos = k
                    continue
                if cr < 0:
                    if not final:
                        # Only a run of text can still become an ASCII reply.
                        for m in _NOT_TEXT.finditer(buf, pos, n):
                            junk = pos if junk < 0 else junk
                            pos = m.end()
                        break
                    junk = pos if junk < 0 else junk
                    pos = n
                    break
                start = _ascii_start(buf, pos, cr, self.expect)
                if start >= 0:
                    if start > pos and junk < 0:
                        junk = pos
                    if junk >= 0:
                        self._bad(buf[junk:start])
                        junk = -1
                    out.append(Reply(False, bytes(buf[start : cr - 4])))
                    pos = cr + 1
                    continue
                junk = pos if junk < 0 else junk
                pos = cr + 1
                continue
            junk = pos if junk < 0 else junk
            pos += 1
        if junk >= 0 and pos < n:
            # Bytes still pending: hold the junk before them, so that one bad
            # reply is reported as one run.
            del buf[:junk]
            self._skip = pos - junk
            return out
        if junk >= 0:
            self._bad(buf[junk:pos])
        del buf[:pos]
        self._skip = 0
        return out


def _binary_at(buf: bytearray, pos: int, n: int) -> tuple[int, bytes]:
    """``(end, body)`` of a good BX frame at ``pos``; end 0 if incomplete,
    -1 if not one, ``-end`` if a complete frame whose body CRC is bad."""
    if n - pos < 6:
        return (0, b"") if n - pos < 2 or buf[pos + 1] == 0xA5 else (-1, b"")
    if buf[pos + 1] != 0xA5:
        return -1, b""
    t16 = _T16  # the 4-byte header CRC, inline: two words
    head = t16[t16[0xA5C4] ^ (buf[pos + 2] | buf[pos + 3] << 8)]
    if head != buf[pos + 4] | buf[pos + 5] << 8:
        return -1, b""
    size = buf[pos + 2] | buf[pos + 3] << 8
    if size < 3 or size > MAX_BX_BODY:
        return -1, b""
    end = pos + 8 + size
    if n < end:
        return 0, b""
    body = bytes(buf[pos + 6 : end - 2])
    if crc16(body) != buf[end - 2] | buf[end - 1] << 8:
        return -end, b""  # skip it whole: the header's CRC says it is a frame
    return end, body


def _ascii_start(
    buf: bytearray, pos: int, cr: int, expect: Callable[[bytes], object] | None
) -> int:
    """Start >= pos of the good ASCII reply ending at ``cr``, or -1.

    The earliest start whose CRC checks and whose payload ``expect``
    accepts; without such a one, the latest start whose CRC checks.
    """
    body_end = cr - 4
    if body_end - pos < 1 or not _HEX4.fullmatch(buf, body_end, cr):
        return -1
    want = int(buf[body_end:cr], 16)
    first = max(pos, body_end - MAX_ASCII_REPLY)
    for m in _NOT_TEXT.finditer(buf, first, body_end):
        first = m.end()
    latest = -1
    for start in range(first, body_end):
        if crc16(buf[start:body_end]) == want:
            if expect is None or expect(bytes(buf[start:body_end])):
                return start
            latest = start
    return latest


def _fault_kind(raw: bytes | bytearray) -> tuple[str, str]:
    """``(kind, reason)`` of a run of bad bytes, for the counters and the log."""
    if raw[:2] == b"\xc4\xa5" and len(raw) >= 6:
        size = raw[2] | raw[3] << 8
        if crc16(bytes(raw[:4])) == raw[4] | raw[5] << 8 and size <= MAX_BX_BODY:
            if len(raw) < size + 8:
                return (
                    "truncated",
                    f"truncated BX reply ({len(raw)} of {size + 8} bytes)",
                )
            return "bad_crc", "BX reply with a bad body CRC"
    text = raw.rstrip(b"\n")
    if (
        text.endswith(b"\r")
        and len(text) >= 6
        and _HEX4.fullmatch(text, len(text) - 5, len(text) - 1)
    ):
        return "bad_crc", "reply with a bad CRC"
    if b"\r" not in raw and not _NOT_TEXT.search(raw):  # a reply cut short
        return "truncated", "truncated reply (its end never came)"
    return "junk", "junk bytes (not an NDI reply)"
