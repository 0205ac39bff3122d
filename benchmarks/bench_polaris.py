"""NDI Polaris: BX/TX reply parsing and a live driver loop, on one core.

Targets (issue 5): parse at least 50,000 BX replies/s, and keep up with a
60 Hz Polaris with CPU to spare. Issue 12: at least 55 frames/s from a 60 Hz
camera with 5 % of replies dropped, and with 50 ms of link latency where
polls are pipelined; ``open()`` through one fault at any setup reply.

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
import warnings
from functools import partial

import numpy as np

from benchmarks._util import cable_pulls, pin_one_core, print_table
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
                        "repeats": dev.early_polls,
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


def _frames_per_s(dev, seconds: float) -> tuple[float, int]:
    """Frames/s read by iterating (errors ridden out), and the longest gap in ms."""
    n, t0, last, gap = 0, time.perf_counter(), time.perf_counter(), 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # WARNING replies
        for _ in dev:
            now = time.perf_counter()
            n, gap, last = n + 1, max(gap, now - last), now
            if now - t0 >= seconds:
                break
    return n / (time.perf_counter() - t0), round(1e3 * gap)


def fault_table(seconds: float = 5.0) -> None:
    """Frames/s of a 60 Hz camera under each fault, over a pty."""
    tools = {"wrist": synthetic_rom("wrist"), "tool": synthetic_rom("tool")}
    cases = [
        ("none", 1, {}),
        ("5 % of replies dropped", 1, {"drop_rate": 0.05}),
        ("5 % of replies dropped", 8, {"drop_rate": 0.05}),
        ("5 % corrupt (one byte)", 1, {"corrupt_rate": 0.05}),
        ("5 % truncated", 1, {"truncate_rate": 0.05}),
        ("5 % split in two", 1, {"split_rate": 0.05}),
        ("50 ms latency", 1, {"latency": 0.05}),
        ("50 ms latency", 8, {"latency": 0.05}),
        ("50 ms latency, 5 % dropped", 8, {"latency": 0.05, "drop_rate": 0.05}),
    ]
    rows = []
    for label, in_flight, faults in cases:
        emu = PolarisEmulator(seed=1)
        with emu.serve_pty():
            url = emu.server.device_url("polaris")
            with Polaris(
                url, tools=tools, init_delay=0, comm_delay=0.01, max_in_flight=in_flight
            ) as dev:
                dev.read(timeout=2.0)
                for key, value in faults.items():
                    setattr(emu.faults, key, value)
                dev.read(timeout=2.0)
                stats0 = dev.stats.as_dict()
                rate, gap = _frames_per_s(dev, seconds)
                emu.faults.clear()
                stats = {k: v - stats0[k] for k, v in dev.stats.as_dict().items()}
                rows.append(
                    {
                        "fault": label,
                        "in flight": in_flight,
                        "frames/s": f"{rate:.1f}",
                        "longest gap ms": gap,
                        "timeouts": stats["timeouts"],
                        "corrupt": stats["corrupt"],
                        "skipped": stats["dropped"],
                    }
                )
    print(
        f"\nTracking under faults (60 Hz camera, pty, BX, 2 tools), {seconds:.0f} s each:"
    )
    print_table(
        rows,
        [
            "fault",
            "in flight",
            "frames/s",
            "longest gap ms",
            "timeouts",
            "corrupt",
            "skipped",
        ],
    )
    print(
        "(one poll in flight waits a round trip per frame: about 1 / (latency + "
        "a frame period) frames/s over a slow link)"
    )


def recovery_table() -> None:
    """Time to open with one fault at a setup reply; time to recover a cable pull."""
    tools = {"wrist": synthetic_rom("wrist"), "tool": synthetic_rom("tool")}
    emu = PolarisEmulator(reset_delay=0.0)
    with emu.serve_pyserial() as address:
        Polaris(
            f"polaris+pyserial://{address}", tools=tools, init_delay=0
        ).open().close()
    n_setup = list(emu.commands).index("TSTART:5423") + 1  # INIT ... TSTART
    rows = []
    for kind in ("none", "drop", "corrupt", "truncate"):
        times = []
        for i in [0] if kind == "none" else range(n_setup):
            emu = PolarisEmulator(reset_delay=0.0)
            if kind != "none":
                emu.faults.pass_next(i)
                getattr(emu.faults, f"{kind}_next")()
            with emu.serve_pyserial() as address:
                t0 = time.perf_counter()
                dev = Polaris(
                    f"polaris+pyserial://{address}", tools=tools, init_delay=0
                )
                dev.open()
                times.append(time.perf_counter() - t0)
                dev.close()
        rows.append(
            {
                "setup fault": kind
                if kind == "none"
                else f"one {kind}, each reply in turn",
                "opens": len(times),
                "mean open s": f"{np.mean(times):.3f}",
                "max open s": f"{np.max(times):.3f}",
            }
        )
    print("\nopen() with one fault at a setup reply (default timeouts, in process):")
    print_table(rows, ["setup fault", "opens", "mean open s", "max open s"])
    import tempfile
    from pathlib import Path

    link = Path(tempfile.mkdtemp()) / "ttyPOL"
    emu = PolarisEmulator(reset_on_disconnect=False)
    with emu.serve_pty(link=link):
        dev = Polaris(emu.server.device_url("polaris"), tools=tools, init_delay=0)
        recoveries = cable_pulls(emu, dev.open())
    print(
        f"\nCable pulled for 0.5 s and plugged back (pty): first frame "
        f"{np.mean(recoveries):.2f} s after the replug on average (max "
        f"{np.max(recoveries):.2f} s, {len(recoveries)} pulls; outage per pull "
        f"{dev.stats.outage_s / dev.stats.outages:.2f} s)"
    )


def main() -> None:
    pin_one_core()
    parser_table()
    driver_table()
    fault_table()
    recovery_table()


if __name__ == "__main__":
    main()
