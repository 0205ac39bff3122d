"""NDI Polaris: BX/TX reply parsing and a live driver loop, on one core.

Targets (issue 5): parse at least 50,000 BX replies/s, and keep up with a
60 Hz Polaris with CPU to spare.

Peers, side by side in one process, on the same replies:

- :class:`ReplyReader` (framing and both CRCs) + :func:`parse_bx`, one reply
  per ``feed`` (the driver's path) and 64 KiB per ``feed`` (catching up);
- :func:`parse_bx` alone on bodies already framed (no CRC);
- the same framing with a bitwise CRC-16 loop, the way a straightforward
  port of ndicapi's ``CalcCRC16`` computes it, to show what the table CRC
  buys;
- TX text replies through the reader and :func:`parse_tx`.

The driver loop polls the emulator (served in another thread) over a pty, TCP
and the in-process pyserial URL at 60 Hz and at faster camera rates, and
reports the driver thread's own CPU time (``time.thread_time``) per frame
and as a share of one core.
"""

from __future__ import annotations

import struct
import time
from functools import partial

import numpy as np

from benchmarks._util import pin_one_core, print_table
from handtool.devices.polaris import Polaris, PolarisEmulator, synthetic_rom
from handtool.devices.polaris.codec import (
    ReplyReader,
    ToolRecord,
    TrackingReply,
    crc16_hex,
    encode_bx,
    encode_tx,
    parse_bx,
    parse_tx,
)

TARGET = 50_000


def _replies(n: int, n_tools: int) -> tuple[list[bytes], list[bytes]]:
    rng = np.random.default_rng(0)
    bx, tx = [], []
    for i in range(n):
        tools = []
        for h in range(n_tools):
            q = rng.normal(size=4)
            q /= np.linalg.norm(q)
            if h == 1 and i % 10 == 0:
                tools.append(ToolRecord(10 + h, "missing", port_status=0x31, frame=i))
                continue
            p = rng.uniform(-500, 500, 3)
            tools.append(ToolRecord(10 + h, "ok", tuple(q), tuple(p), 0.2, 0x31, i))
        reply = TrackingReply(tuple(tools), 0)
        bx.append(encode_bx(reply))
        text = encode_tx(reply)
        tx.append(text + crc16_hex(text) + b"\r")
    return bx, tx


def _bitwise_crc(data: bytes) -> int:
    crc = 0
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return crc


def _best(fn, repeat: int = 7) -> float:
    """Least CPU time of this thread over ``repeat`` runs (the machine may be
    shared: CPU time is not inflated by other processes, wall time is)."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.thread_time()
        fn()
        best = min(best, time.thread_time() - t0)
    return best


def _reader_one_by_one(replies: list[bytes], parse) -> None:
    reader = ReplyReader()
    n = 0
    for wire in replies:
        for r in reader.feed(wire):
            parse(r.payload)
            n += 1
    assert n == len(replies)


def _reader_chunks(replies: list[bytes], parse, size: int = 65536) -> None:
    data = b"".join(replies)
    reader = ReplyReader()
    n = 0
    for i in range(0, len(data), size):
        for r in reader.feed(data[i : i + size]):
            parse(r.payload)
            n += 1
    assert n == len(replies)


def _parse_only(bodies: list[bytes]) -> None:
    for body in bodies:
        parse_bx(body)


def _bitwise_framing(replies: list[bytes]) -> None:
    for wire in replies:
        size = struct.unpack_from("<H", wire, 2)[0]
        assert _bitwise_crc(wire[:4]) == struct.unpack_from("<H", wire, 4)[0]
        body = wire[6 : 6 + size]
        assert _bitwise_crc(body) == struct.unpack_from("<H", wire, 6 + size)[0]
        parse_bx(body)


def parser_table(n: int = 5000) -> None:
    rows = []
    ref = None
    for n_tools in (2, 6):
        bx, tx = _replies(n, n_tools)
        bodies = [w[6:-2] for w in bx]
        peers = [
            (
                "BX",
                "reader + parse_bx, one reply per feed",
                partial(_reader_one_by_one, bx, parse_bx),
            ),
            (
                "BX",
                "reader + parse_bx, 64 KiB per feed",
                partial(_reader_chunks, bx, parse_bx),
            ),
            ("BX", "parse_bx alone (no framing, no CRC)", partial(_parse_only, bodies)),
            ("BX", "framing with a bitwise CRC loop", partial(_bitwise_framing, bx)),
            (
                "TX",
                "reader + parse_tx, one reply per feed",
                partial(_reader_one_by_one, tx, parse_tx),
            ),
        ]
        for kind, how, fn in peers:
            rate = n / _best(fn)
            ref = ref or rate
            rows.append(
                {
                    "tools": n_tools,
                    "reply": kind,
                    "how": how,
                    "bytes": len(bx[0]) if kind == "BX" else len(tx[0]),
                    "replies/s": f"{rate:,.0f}",
                    "us/reply": f"{1e6 / rate:.1f}",
                    "x target": f"{rate / TARGET:.2f}",
                    "x first row": f"{rate / ref:.2f}",
                }
            )
    print(f"Reply parsing, one core, {n} replies each (least CPU time of 7 runs):")
    print_table(
        rows,
        [
            "tools",
            "reply",
            "how",
            "bytes",
            "replies/s",
            "us/reply",
            "x target",
            "x first row",
        ],
    )


def driver_table(seconds: float = 2.0) -> None:
    tools = {"wrist": synthetic_rom("wrist"), "tool": synthetic_rom("tool")}
    rows = []
    for transport, rate in (
        ("pty", 60.0),
        ("tcp", 60.0),
        ("pyserial", 60.0),
        ("pty", 600.0),
        ("pty", 3000.0),
    ):
        emu = PolarisEmulator(frame_rate=rate)
        with emu.serve(transport):
            url = emu.server.device_url("polaris")
            with Polaris(
                url, tools=tools, frame_rate=rate, init_delay=0, comm_delay=0.01
            ) as dev:
                dev.read(timeout=2.0)
                c0, n0, d0 = time.thread_time(), dev.stats.received, dev.stats.dropped
                t0 = time.perf_counter()
                while time.perf_counter() - t0 < seconds:
                    dev.read(timeout=0.5)
                cpu, wall = time.thread_time() - c0, time.perf_counter() - t0
                got = dev.stats.received - n0
                rows.append(
                    {
                        "transport": transport,
                        "camera Hz": f"{rate:.0f}",
                        "frames": got,
                        "expected": round(rate * wall),
                        "skipped": dev.stats.dropped - d0,
                        "repeats": dev.stats.duplicates,
                        "corrupt": dev.stats.corrupt,
                        "driver CPU %": f"{100 * cpu / wall:.1f}",
                        "CPU us/frame": f"{1e6 * cpu / max(got, 1):.0f}",
                    }
                )
    print(
        f"\nDriver loop (BX polling, 2 tools) against the emulator, {seconds:.0f} s each:"
    )
    print_table(
        rows,
        [
            "transport",
            "camera Hz",
            "frames",
            "expected",
            "skipped",
            "repeats",
            "corrupt",
            "driver CPU %",
            "CPU us/frame",
        ],
    )
    print(
        "(60 Hz is the real need; 'skipped' are camera frames no poll saw, 'repeats' polls that came too early.)"
    )


def main() -> None:
    pin_one_core()
    parser_table()
    driver_table()


if __name__ == "__main__":
    main()
