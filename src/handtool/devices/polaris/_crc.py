"""CRC-16/ARC, the checksum of the NDI Combined API.

Polynomial 0x8005, reflected (0xA001), initial value 0, no final xor; its
check value over ``b"123456789"`` is 0xBB3D. A command's CRC covers every
character before it (name and colon included); a reply's covers its payload.
"""

from __future__ import annotations

import array
import sys

import numpy as np

__all__ = ["crc16", "crc16_hex"]


def _table() -> tuple[list[int], array.array]:
    one = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
        one.append(crc)
    # Two bytes at a time: a 16-bit register absorbs a whole 16-bit word, so
    # crc' = T16[crc ^ word] with T16 built from the byte table.
    t8 = np.array(one, dtype=np.int64)
    word = np.arange(65536, dtype=np.int64)
    c = t8[word & 0xFF] ^ (word >> 8)
    two = (c >> 8) ^ t8[c & 0xFF]
    # An array of uint16 (128 KiB, stays in cache) rather than a list of
    # 65536 int objects (2.5 MiB, cache misses on a busy machine).
    return one, array.array("H", two.astype(np.uint16).tobytes())


_T8, _T16 = _table()
_LITTLE = sys.byteorder == "little"

# Long messages: a CRC with initial value 0 is linear in the message, so it
# is the xor over bytes of "byte b followed by k zero bytes", one table
# lookup per byte done by numpy. Built on first use (1 MiB, ~10 ms).
_NP_MIN = 128  # shorter messages are faster in the Python loop
_NP_MAX = 2048
_np_flat: np.ndarray | None = None
_np_rows: np.ndarray | None = None


def _numpy_tables() -> tuple[np.ndarray, np.ndarray]:
    global _np_flat, _np_rows
    if _np_flat is None:
        t8 = np.array(_T8, dtype=np.uint16)
        table = np.empty((_NP_MAX, 256), np.uint16)
        c = t8.copy()
        for k in range(_NP_MAX):
            table[k] = c
            c = (c >> 8) ^ t8[c & 0xFF]
        _np_rows = np.arange(_NP_MAX - 1, -1, -1, dtype=np.intp) * 256
        _np_flat = table.ravel()
    assert _np_rows is not None  # set with _np_flat, above or before
    return _np_flat, _np_rows


def crc16(data: bytes | bytearray | memoryview, crc: int = 0) -> int:
    """CRC-16/ARC of ``data``, continuing from ``crc``.

    Parameters
    ----------
    data : bytes-like
    crc : int, default=0
        A running CRC to continue from.

    Returns
    -------
    int
        The CRC, 0 to 0xFFFF.

    Examples
    --------
    >>> hex(crc16(b"123456789"))
    '0xbb3d'
    >>> f"{crc16(b'INIT:'):04X}", f"{crc16(b'OKAY'):04X}"
    ('E3A5', 'A896')
    >>> crc16(b"OKAY" + crc16(b"OKAY").to_bytes(2, "little"))  # residue
    0
    """
    mv = memoryview(data).cast("B")
    n = len(mv)
    if _NP_MIN <= n <= _NP_MAX and not crc:
        flat, rows = _numpy_tables()
        index = rows[_NP_MAX - n :] + np.frombuffer(mv, np.uint8)
        return int(np.bitwise_xor.reduce(flat.take(index)))
    t16 = _T16
    if n >= 2:
        words = mv[: n & ~1].cast("H") if _LITTLE else None
        if words is not None:
            for w in words:
                crc = t16[crc ^ w]
        else:  # pragma: no cover - big-endian hosts
            for i in range(0, n & ~1, 2):
                crc = t16[crc ^ (mv[i] | mv[i + 1] << 8)]
    if n & 1:
        crc = (crc >> 8) ^ _T8[(crc ^ mv[n - 1]) & 0xFF]
    return crc


def crc16_hex(data: bytes | bytearray | memoryview) -> bytes:
    """The CRC as the 4 uppercase hex digits NDI puts on the wire.

    Examples
    --------
    >>> crc16_hex(b"TX:0801")
    b'C19B'
    """
    return b"%04X" % crc16(data)
