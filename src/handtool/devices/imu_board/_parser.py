"""Byte stream -> board frames: line splitting, resynchronisation, counters."""

from __future__ import annotations

import math
import re
import time
import zlib
from collections import deque
from collections.abc import Callable

import numpy as np

from ...exceptions import ProtocolError
from .._base import CorruptRecord
from ._codec import (
    _HEX8,
    _HX_MAX,
    _HX_MIN,
    _U32,
    _U64,
    LEGACY_SCALE,
    Q14_SCALE,
    DecodedLine,
    decode_line,
)
from ._frame import BoardFrame

__all__ = ["DIALECTS", "BoardParser"]

#: Accepted values of the ``dialect`` option.
DIALECTS = ("auto", "v1", "legacy")

_HALF = 1 << 31
# A line of text the firmware prints (a boot banner): printable ASCII with a
# letter, none of the JSON characters a cut or garbled board line has.
_NOT_TEXT = re.compile(rb'[{}\[\]"\x00-\x1f\x7f-\xff]')
_LETTER = re.compile(rb"[A-Za-z]")
_MARK = b'{"'
_SALVAGE_HEAD = re.compile(rb'\{"SC":\[(-?[0-9]{1,8})\]')
_SALVAGE_SENSOR = re.compile(
    rb',"S([0-9]{1,2})":\[(-?[0-9]{1,5}),(-?[0-9]{1,5}),(-?[0-9]{1,5}),(-?[0-9]{1,5})\]'
)
_SCALE = {"v1": Q14_SCALE, "legacy": LEGACY_SCALE}
_TO_WXYZ = [3, 0, 1, 2]
# Any component outside int16 (|c| >= 32768) makes the squared norm exceed
# this, while good quaternions stay far below it (Q14 at 1.1: about 3.2e8).
_INT16_NORM2 = 32767**2
_MAX, _ALL = np.maximum.reduce, np.logical_and.reduce
# JSON integers (no leading zeros) for the canonical-line fast path.
_I = rb"-?(?:0|[1-9][0-9]{0,4})"
_U = rb"(?:0|[1-9][0-9]{0,19})"
_C = rb"-?(?:0|[1-9][0-9]{0,7})"
_B = rb"(?:25[0-5]|2[0-4][0-9]|1[0-9][0-9]|[1-9]?[0-9])"  # 0-255
# Raw CALIB_STAT byte -> (sys, gyro, accel, mag), bits 7-6, 5-4, 3-2, 1-0.
_CAL_TABLE = np.array(
    [[(b >> 6) & 3, (b >> 4) & 3, (b >> 2) & 3, b & 3] for b in range(256)],
    dtype=np.uint8,
)
_CAL_TABLE.flags.writeable = False
# A row: (dialect, q, cal, seq, time_us, hx_counter, counts, hx_time_us, line,
# bad_entries); q/cal are comma-separated text (fast path, wire order) or
# lists (decoded); counts is None for a legacy line without a usable "SC".
_Row = tuple


class BoardParser:
    """Turn the glove board's byte stream into :class:`BoardFrame` objects.

    Feed it bytes as they arrive, in chunks of any size; it returns the
    frames completed by each chunk. It recognises both dialects per line
    (see :mod:`handtool.devices.imu_board`), and never raises on bad input:

    - a line that does not decode is passed to ``on_corrupt`` with its
      bytes and the reason, and counted;
    - garbage glued in front of a line without a newline is split off (the
      parser retries from every ``{"`` in the line), so the frame survives;
    - a run of more than ``max_line`` bytes without a newline is reported in
      pieces, and the parser resynchronises on the next line start;
    - gaps in the v1 sequence number are counted in :attr:`dropped`, repeats
      in :attr:`duplicates` (and not delivered), a board restart (sequence
      or clock going backwards) in :attr:`restarts`.

    Canonical lines (exactly as the protocol page spells them) take a fast
    path without a JSON parser; any other line goes through
    :func:`decode_line`, which accepts the same lines and more.

    Parameters
    ----------
    n_sensors : int, default=12
        IMUs per frame.
    dialect : {"auto", "v1", "legacy"}, default="auto"
        ``"auto"`` accepts both; otherwise lines of the other dialect are
        corrupt.
    max_line : int, default=2048
        Longest accepted line in bytes (a v1 frame line is at most 510).
    norm_tolerance : float, default=0.1
        A raw quaternion whose norm (after the dialect's scale) is further
        than this from 1 is not valid.
    salvage_truncated : bool, default=False
        A legacy frame line cut short (the original firmware's 300-byte
        buffer cuts every full 12-sensor line) still yields a frame with the
        sensors that arrived complete; the others are not valid. The line is
        reported as corrupt all the same, with how many sensors were kept.
    on_corrupt : callable (raw: bytes, reason: str) -> None, optional
        Called for every bad piece of input. By default the parser keeps
        them in :attr:`corrupt_log`.

    Attributes
    ----------
    dialect_seen : str or None
        Dialect of the last decoded line.
    info : dict
        The content of the last v1 info line.
    frames, corrupt, dropped, duplicates, restarts, hx711_dropped, blank : int
        Counters. ``hx711_dropped`` counts gaps in the v1 HX711 counter
        (samples the board converted but never sent); ``blank`` counts empty
        lines, which carry no data.
    text : int
        Lines of plain text (boot banners, firmware messages: printable
        ASCII with a letter and no JSON brackets or quotes). They are not
        board data and not corrupt; the last 100 are in :attr:`text_log`.
    partial : int
        Frames delivered with at least one sensor entry absent or malformed.
    bad_entries : ndarray of int64, shape (n_sensors,)
        Per sensor, the frames whose entry for it was absent or malformed
        (that sensor not ``valid`` in the frame, the others kept).
    text_log : deque of bytes

    Examples
    --------
    >>> from handtool.devices.imu_board.codec import encode_v1_frame
    >>> def line(seq):
    ...     return encode_v1_frame(seq=seq, time_us=10_000 * seq, q=[16384, 0, 0, 0] * 12,
    ...                            cal=[255] * 12, hx=(seq, 500, 9_000))
    >>> p = BoardParser()
    >>> p.feed(b"\\x00garbage\\n" + line(1)[:100]), p.corrupt
    ([], 1)
    >>> frames = p.feed(line(1)[100:] + b"\\xff\\xfe" + line(4))
    >>> [f.counter for f in frames], p.dropped, p.corrupt
    ([1, 4], 2, 2)
    >>> frames[0].quaternions[0], frames[0].calibration[0]
    (array([1., 0., 0., 0.]), array([3, 3, 3, 3], dtype=uint8))
    >>> print(p.corrupt_log[1].reason)
    garbage before a line (not a board line ...)
    """

    def __init__(
        self,
        *,
        n_sensors: int = 12,
        dialect: str = "auto",
        max_line: int = 2048,
        norm_tolerance: float = 0.1,
        salvage_truncated: bool = False,
        on_corrupt: Callable[[bytes, str], None] | None = None,
    ) -> None:
        if dialect not in DIALECTS:
            raise ValueError(
                f"dialect={dialect!r} is not one of {list(DIALECTS)!r}; use 'auto' "
                "unless the board's dialect is known."
            )
        if not isinstance(n_sensors, int) or not 1 <= n_sensors <= 64:
            raise ValueError(f"n_sensors={n_sensors!r} must be an integer in [1, 64].")
        if not isinstance(max_line, int) or max_line < 64:
            raise ValueError(f"max_line={max_line!r} must be an integer >= 64.")
        if not norm_tolerance > 0:
            raise ValueError(f"norm_tolerance={norm_tolerance!r} must be positive.")
        self.n_sensors = n_sensors
        self.dialect = dialect
        self.max_line = max_line
        self.norm_tolerance = float(norm_tolerance)
        self.salvage_truncated = bool(salvage_truncated)
        # Accepted squared raw norms per dialect, from norm_tolerance.
        # (Integers: squared norms of integer quaternions are exact, and numpy
        # compares int64 with a Python int three times faster than with a float.)
        self._bounds = {
            d: (
                math.ceil((max(0.0, 1 - norm_tolerance) * sc) ** 2),
                math.floor(((1 + norm_tolerance) * sc) ** 2),
            )
            for d, sc in _SCALE.items()
        }
        self.corrupt_log: deque[CorruptRecord] = deque(maxlen=10_000)
        self._on_corrupt = on_corrupt
        self.dialect_seen: str | None = None
        self.info: dict = {}
        self.frames = self.corrupt = self.dropped = self.duplicates = 0
        self.restarts = self.hx711_dropped = self.blank = 0
        self.text = self.partial = 0
        self._cut = False
        self.bad_entries = np.zeros(n_sensors, dtype=np.int64)
        self.text_log: deque[bytes] = deque(maxlen=100)
        self._buf = b""
        self._legacy_cal = [0] * n_sensors  # raw CALIB_STAT bytes
        self._counter = -1  # counter of the last frame
        self._seq: int | None = None  # last v1 seq, raw
        self._t = -1  # last v1 board time
        self._offset = 0  # counter - seq
        self._hx_raw: int | None = None  # last v1 HX711 counter, raw
        self._hx_counter = -1
        self._hx_counts = 0
        self._hx_time = -1
        self._hx_offset = 0
        self._v1_re = _v1_regex(n_sensors)
        self._legacy_re = _legacy_regex(n_sensors)

    def __repr__(self) -> str:
        return (
            f"BoardParser(dialect={self.dialect!r}, seen={self.dialect_seen!r}, "
            f"frames={self.frames}, corrupt={self.corrupt}, dropped={self.dropped})"
        )

    # --------------------------------------------------------------- input
    def feed(self, data: bytes, host_ns: int | None = None) -> list[BoardFrame]:
        """Consume bytes; return the frames they completed, in order.

        Parameters
        ----------
        data : bytes
            The next bytes of the stream, any size.
        host_ns : int, optional
            Host ``time.monotonic_ns()`` when they were read (default: now).

        Returns
        -------
        frames : list of BoardFrame
        """
        if host_ns is None:
            host_ns = time.monotonic_ns()
        buf = self._buf + data if self._buf else bytes(data)
        if b"\n" not in buf:
            self._buf = self._trim(buf)
            return []
        lines = buf.split(b"\n")
        self._buf = self._trim(lines.pop())
        rows: list[_Row] = []
        for line in lines:
            self._line(line, rows)
        return self._build(rows, host_ns) if rows else []

    def flush(
        self, host_ns: int | None = None, *, reason: str = ""
    ) -> list[BoardFrame]:
        """End of stream: decode or report the bytes after the last newline.

        Parameters
        ----------
        host_ns : int, optional
            Host time for a frame completed by the flush.
        reason : str, default=""
            Why the stream ended, added to the corrupt record of a partial
            line (e.g. ``"connection lost mid-line"``).

        Returns
        -------
        frames : list of BoardFrame
            The last line's frame, if it was complete without its newline.
        """
        buf, self._buf = self._buf, b""
        if not buf:  # nothing pending: no line, not even a blank one
            return []
        rows: list[_Row] = []
        self._line(buf, rows, suffix=f" ({reason})" if reason else "")
        if not rows:
            return []
        return self._build(rows, time.monotonic_ns() if host_ns is None else host_ns)

    # ------------------------------------------------------------ internals
    def _report(self, raw: bytes, reason: str) -> None:
        self.corrupt += 1
        if self._on_corrupt is None:
            self.corrupt_log.append(
                CorruptRecord(time.monotonic_ns(), bytes(raw), reason)
            )
        else:
            self._on_corrupt(bytes(raw), reason)

    def _trim(self, buf: bytes) -> bytes:
        """Bound the unterminated tail: report what can no longer be a line."""
        while len(buf) > self.max_line:
            # Keep from the next possible line start; without one, keep only
            # the last byte (it may be the '{' of a start split by the read).
            k = buf.find(_MARK, 1)
            cut = k if k >= 0 else len(buf) - 1
            self._report(
                buf[:cut], f"over-long line: {len(buf)} bytes without a newline"
            )
            buf = buf[cut:]
            self._cut = True  # what follows is the rest of it, not a text line
        return buf

    def _decode(self, line: bytes) -> DecodedLine:
        d = decode_line(line, n_sensors=self.n_sensors)
        if self.dialect != "auto" and d.dialect != self.dialect:
            raise ProtocolError(
                f"{d.dialect} line while the parser expects dialect={self.dialect!r}",
                raw=line,
            )
        return d

    def _line(self, line: bytes, rows: list[_Row], suffix: str = "") -> None:
        """Turn one line into a row for :meth:`_build`, a state change or a report."""
        line = line.strip()
        if not line:
            self.blank += 1
            return
        row = self._fast(line)
        if row is not None:
            rows.append(row)
            return
        cut, self._cut = self._cut, False
        if (
            not cut
            and len(line) <= self.max_line
            and _NOT_TEXT.search(line) is None
            and _LETTER.search(line) is not None
        ):
            self.text += 1
            self.text_log.append(line)
            return
        try:
            d = self._decode(line)
        except ProtocolError as err:
            d = self._resync(line, err, suffix)
            if d is None:
                return
        self.dialect_seen = d.dialect
        if d.kind == "frame":
            bad = tuple(d.bad_entries)
            if d.dialect == "v1":
                n, counts, hx_t = (-1, 0, -1) if d.hx is None else d.hx
                rows.append(
                    ("v1", d.q, d.cal, d.seq, d.time_us, n, counts, hx_t, line, bad)
                )
            else:
                cal = list(self._legacy_cal)
                counts = None if d.hx is None else d.hx[1]
                rows.append(("legacy", d.q, cal, -1, -1, -1, counts, -1, line, bad))
        elif d.kind == "calibration":
            for sensor, (s, g, a, m) in d.calibration.items():
                self._legacy_cal[sensor] = (s << 6) | (g << 4) | (a << 2) | m
        else:
            self.info = d.info

    def _fast(self, line: bytes) -> _Row | None:
        """A canonical frame line as a row, numbers left as text; else None."""
        if line.startswith(b'{"v":1,') and self.dialect != "legacy":
            if len(line) < 10 or line[-9] != 0x2A:  # '*'
                return None
            body, crc = line[:-9], line[-8:]
            if _HEX8.fullmatch(crc) is None or zlib.crc32(body) != int(crc, 16):
                return None
            m = self._v1_re.fullmatch(body)
            if m is None:
                return None
            seq, t, q, cal, n, counts, hx_t = m.groups()
            seq, t, n, counts, hx_t = int(seq), int(t), int(n), int(counts), int(hx_t)
            if seq > _U32 or n > _U32 or t > _U64 or hx_t > _U64:
                return None
            if not _HX_MIN <= counts <= _HX_MAX:
                return None
            self.dialect_seen = "v1"
            return ("v1", q, cal, seq, t, n, counts, hx_t, line, ())
        if line.startswith(b'{"SC":') and self.dialect != "v1":
            m = self._legacy_re.fullmatch(line)
            if m is None:
                return None
            g = m.groups()
            counts = int(g[0])
            if not _HX_MIN <= counts <= _HX_MAX:
                return None
            self.dialect_seen = "legacy"
            cal = list(self._legacy_cal)
            return ("legacy", b",".join(g[1:]), cal, -1, -1, -1, counts, -1, line, ())
        return None

    def _resync(
        self, line: bytes, err: ProtocolError, suffix: str
    ) -> DecodedLine | None:
        """Find a line glued behind garbage; report what does not decode."""
        k = line.find(_MARK, max(1, len(line) - self.max_line))
        while k >= 0:
            try:
                d = self._decode(line[k:])
            except ProtocolError:
                k = line.find(_MARK, k + 1)
                continue
            self._report(line[:k], f"garbage before a line ({err}){suffix}")
            return d
        reason = str(err)
        if len(line) > self.max_line:
            reason = (
                f"over-long line: {len(line)} bytes > max_line={self.max_line} ({err})"
            )
        elif _looks_truncated(line):
            reason = f"truncated line of {len(line)} bytes ({err})"
            if len(line) in (299, 300):
                reason += "; the legacy firmware's 300-byte buffer cuts long lines"
            if self.salvage_truncated and self.dialect != "v1":
                d = self._salvage(line)
                if d is not None:
                    kept = self.n_sensors - len(d.missing)
                    reason += f"; salvaged {kept} of {self.n_sensors} sensors"
                    self._report(line, reason + suffix)
                    return d
        self._report(line, reason + suffix)
        return None

    def _salvage(self, line: bytes) -> DecodedLine | None:
        """The complete sensors at the front of a cut legacy frame line."""
        m = _SALVAGE_HEAD.match(line)
        if m is None:
            return None
        counts = int(m.group(1))
        if not _HX_MIN <= counts <= _HX_MAX:
            return None
        q = [0] * (4 * self.n_sensors)
        pos, i = m.end(), 0
        while i < self.n_sensors:
            s = _SALVAGE_SENSOR.match(line, pos)
            if s is None or int(s.group(1)) != i:
                break
            x, y, z, w = (int(v) for v in s.groups()[1:])
            if max(abs(x), abs(y), abs(z), abs(w)) > 32767:
                return None
            if (x, y, z, w) != (0, 0, 0, 10000):
                q[4 * i : 4 * i + 4] = (w, x, y, z)
            pos, i = s.end(), i + 1
        if i == 0:
            return None
        missing = [j for j in range(self.n_sensors) if not any(q[4 * j : 4 * j + 4])]
        return DecodedLine("frame", "legacy", q=q, hx=(-1, counts, -1), missing=missing)

    def _order(self, row: _Row) -> tuple | None:
        """Sequence and HX711 bookkeeping of one frame, in arrival order.

        Returns (counter, device_time_us, counts, hx711_counter, hx711_new,
        hx711_time_us, dialect), or None for a duplicate.
        """
        dialect, _, _, seq, t, n, counts, hx_t = row[:8]
        if dialect == "v1":
            if self._seq is None:
                self._offset = self._counter + 1 - seq if self._counter >= 0 else 0
            else:
                step = (seq - self._seq) & _U32
                if step == 0:
                    self.duplicates += 1
                    return None
                if step >= _HALF or t < self._t:
                    self.restarts += 1
                    self._offset = self._counter + 1 - seq
                    self._hx_raw = None
                else:
                    self.dropped += step - 1
                    if seq < self._seq:  # wrapped past 2**32
                        self._offset += 1 << 32
            self._seq, self._t = seq, t
            counter = seq + self._offset
            if n < 0:  # "hx":null, no HX711 sample since boot
                self._counter = counter
                return (
                    counter,
                    t,
                    self._hx_counts,
                    self._hx_counter,
                    False,
                    self._hx_time,
                    dialect,
                )
            if self._hx_raw is None:
                new = True
                self._hx_offset = (
                    self._hx_counter + 1 - n if self._hx_counter >= 0 else 0
                )
            else:
                hx_step = (n - self._hx_raw) & _U32
                new = hx_step != 0
                if hx_step >= _HALF:  # went backwards: a reset HX711 counter
                    self._hx_offset = self._hx_counter + 1 - n
                elif new:
                    self.hx711_dropped += hx_step - 1
                    if n < self._hx_raw:
                        self._hx_offset += 1 << 32
            self._hx_raw = n
            self._hx_counter = n + self._hx_offset
            self._hx_time = hx_t
        else:
            counter = self._counter + 1
            self._seq = self._hx_raw = None  # a later v1 frame re-bases on counter
            if counts is None:  # no usable "SC" on this line: the last one holds
                counts, new = self._hx_counts, False
            else:
                new = self._hx_counter < 0 or counts != self._hx_counts
            if new:
                self._hx_counter += 1
        self._counter = counter
        self._hx_counts = counts
        return (counter, t, counts, self._hx_counter, new, self._hx_time, dialect)

    def _build(self, rows: list[_Row], host_ns: int) -> list[BoardFrame]:
        """Rows -> frames: numbers, range checks and normalisation in one go.

        Written for few numpy calls: a driver keeping up in real time builds
        one frame per read, and each call costs a microsecond or more.
        """
        k, n = len(rows), self.n_sensors
        cal_all = None
        if all(type(r[2]) is bytes for r in rows):  # canonical v1: one parse for both
            parts = [x for r in rows for x in (r[1], r[2])]
            block = np.fromstring(b",".join(parts), dtype=np.int64, sep=",")
            block = block.reshape(k, 5 * n)
            q, cal_all = block[:, : 4 * n].reshape(k, n, 4), block[:, 4 * n :]
        else:
            q = _int_block([r[1] for r in rows], (k, n, 4))
        swap = [
            i for i, r in enumerate(rows) if r[0] == "legacy" and type(r[1]) is bytes
        ]
        if swap:  # canonical legacy rows are still x, y, z, w on the wire
            sub = (q if len(swap) == k else q[swap])[:, :, _TO_WXYZ]
            # The legacy firmware's "missing sensor" is identity: never pass it on.
            missing = (sub[..., 0] == 10000) & ~sub[..., 1:].any(axis=-1)
            if missing.any():
                sub[missing] = 0
            if len(swap) == k:
                q = sub
            else:
                q[swap] = sub
        n2 = np.vecdot(q, q)  # exact squared norms, int64
        # A component outside int16 makes the squared norm exceed 32767**2;
        # only then look closer. (cal bytes are range-checked when parsed.)
        # Such a sensor is lost alone: zeros, so not valid.
        if _MAX(n2, axis=None) > _INT16_NORM2:
            out = ((q < -32768) | (q > 32767)).any(axis=2)
            q[out] = 0
            n2[out] = 0
            for i, j in zip(*np.nonzero(out), strict=True):
                rows[i] = (*rows[i][:9], (*rows[i][9], int(j)))
        keep, meta = [], []
        for i, r in enumerate(rows):
            if r[9]:
                self.partial += 1
                for j in r[9]:
                    self.bad_entries[j] += 1
            m = self._order(r)
            if m is not None:
                keep.append(i)
                meta.append(m)
        if not keep:
            return []
        if cal_all is not None:
            cal = cal_all if len(keep) == k else cal_all[keep]
        else:
            cal = _int_block([rows[i][2] for i in keep], (len(keep), n))
        if len(keep) < k:
            q, n2 = q[keep], n2[keep]
        dialects = {m[6] for m in meta}
        if len(dialects) == 1:
            lo, hi = self._bounds[dialects.pop()]
        else:
            lo = np.array([self._bounds[m[6]][0] for m in meta])[:, None]
            hi = np.array([self._bounds[m[6]][1] for m in meta])[:, None]
        valid = (n2 >= lo) & (n2 <= hi)
        norm = np.sqrt(n2)[..., None]
        if _ALL(valid, axis=None):
            qf = q / norm
        else:
            qf = np.divide(
                q, norm, out=np.full(q.shape, np.nan), where=valid[..., None]
            )
        levels = _CAL_TABLE[cal]
        qf.flags.writeable = valid.flags.writeable = levels.flags.writeable = False
        self.frames += len(keep)
        return [
            BoardFrame(host_ns, m[0], qf[j], valid[j], levels[j], *m[1:])
            for j, m in enumerate(meta)
        ]


def _int_block(parts: list, shape: tuple[int, ...]) -> np.ndarray:
    """Integers from comma-separated texts (regex-checked) and/or lists."""
    if len(parts) == 1 and type(parts[0]) is bytes:
        return np.fromstring(parts[0], dtype=np.int64, sep=",").reshape(shape)
    kinds = {type(p) for p in parts}
    if kinds == {bytes}:
        return np.fromstring(b",".join(parts), dtype=np.int64, sep=",").reshape(shape)
    if kinds == {list}:
        return np.array(parts, dtype=np.int64).reshape(shape)
    out = np.empty(shape, dtype=np.int64)
    for i, p in enumerate(parts):
        if type(p) is bytes:
            p = np.fromstring(p, dtype=np.int64, sep=",")
        out[i] = np.reshape(p, shape[1:])
    return out


def _looks_truncated(line: bytes) -> bool:
    """A line that starts like a board line but lacks its proper end."""
    if not line.startswith(b"{"):
        return False
    if line.startswith(b'{"v"'):
        star = line.rfind(b"*")
        return star < 0 or len(line) - star != 9
    return not line.endswith(b"}")


def _v1_regex(n: int) -> re.Pattern[bytes]:
    return re.compile(
        rb'\{"v":1,"seq":(%s),"t":(%s),"q":\[(%s(?:,%s){%d})\],"cal":\[(%s(?:,%s){%d})\],'
        rb'"hx":\[(%s),(%s),(%s)\]\}'
        % (_U, _U, _I, _I, 4 * n - 1, _B, _B, n - 1, _U, _C, _U)
    )


def _legacy_regex(n: int) -> re.Pattern[bytes]:
    sensors = b"".join(
        rb',"S%d":\[(%s,%s,%s,%s)\]' % (i, _I, _I, _I, _I) for i in range(n)
    )
    return re.compile(rb'\{"SC":\[(%s)\]' % _C + sensors + rb"\}")
