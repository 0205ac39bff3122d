"""Glove board: parser throughput and a live driver loop, on one core.

Targets (issue 5): parse at least 50,000 board lines/s, and keep up with
100 Hz x 12 IMUs with CPU to spare.

Peers, side by side in one process:

- the parser's fast path (canonical lines, a strict regex, numbers parsed
  in one numpy call per read) fed a 64 KiB read at a time (a driver catching
  up) and one line at a time (a driver keeping up in real time);
- the same parser fed non-canonical lines (the JSON path);
- the reference decoder :func:`decode_line` alone (JSON, no arrays);
- what the original ROS reader did per line: ``json.loads`` and numpy.

The driver loop reads the emulator over a pty at 100 Hz and faster, and
reports the driver thread's own CPU time per frame and as a share of one
core (``time.thread_time``; the emulator runs in another thread).
"""

from __future__ import annotations

import json
import time

import numpy as np

from benchmarks._util import cable_pulls, pin_one_core, print_table
from handtool.devices.imu_board import (
    BoardEmulator,
    BoardParser,
    IMUBoard,
    demo_streams,
)
from handtool.devices.imu_board.codec import (
    decode_line,
    encode_legacy_frame,
    encode_v1_frame,
    line_crc,
)

TARGET = 50_000


def _lines(n: int) -> dict[str, list[bytes]]:
    rng = np.random.default_rng(0)
    q = rng.normal(size=(n, 12, 4))
    q /= np.linalg.norm(q, axis=2, keepdims=True)
    v1, legacy, loose = [], [], []
    for i in range(n):
        q14 = np.round(q[i] * 16384).astype(int)
        line = encode_v1_frame(
            seq=i,
            time_us=1_000_000 + 10_000 * i,
            q=q14.ravel().tolist(),
            cal=rng.integers(0, 256, 12).tolist(),
            hx=(
                i // 2,
                int(rng.integers(-(2**23), 2**23)),
                1_000_000 + 12_500 * (i // 2),
            ),
        )
        v1.append(line)
        legacy.append(
            encode_legacy_frame(
                int(rng.integers(-(2**20), 2**20)),
                np.round(q[i] * 10000).astype(int)[:, [1, 2, 3, 0]].tolist(),
            )
        )
        body = json.dumps(
            json.loads(line.rstrip()[:-9])
        ).encode()  # spaces: not canonical
        loose.append(body + b"*" + line_crc(body).encode() + b"\r\n")
    return {"v1": v1, "legacy": legacy, "v1 (non-canonical)": loose}


def _best(fn, repeat: int = 7) -> tuple[float, float]:
    """Best wall and best CPU (this thread's) time of ``fn`` over ``repeat`` runs."""
    wall = cpu = float("inf")
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.thread_time()
        fn()
        wall = min(wall, time.perf_counter() - t0)
        cpu = min(cpu, time.thread_time() - c0)
    return wall, cpu


def _feed_chunks(lines: list[bytes], size: int = 65536) -> None:
    data = b"".join(lines)
    p = BoardParser()
    for i in range(0, len(data), size):
        p.feed(data[i : i + size], 0)
    assert p.frames == len(lines) and p.corrupt == 0


def _feed_lines(lines: list[bytes]) -> None:
    p = BoardParser()
    for line in lines:
        p.feed(line, 0)
    assert p.frames == len(lines)


def _decode_only(lines: list[bytes]) -> None:
    for line in lines:
        decode_line(line)


def _ros_style(lines: list[bytes]) -> None:
    """json.loads per line, then one small array per sensor (the study's reader)."""
    for line in lines:
        d = json.loads(line)
        q = np.array([d[f"S{i}"] for i in range(12)], dtype=np.float64)[:, [3, 0, 1, 2]]
        q /= np.linalg.norm(q, axis=1, keepdims=True)


def parser_table(n: int = 4000) -> None:
    sets = _lines(n)
    rows = []
    ref = None
    for name, lines in sets.items():
        peers = [
            ("parser, 64 KiB reads", _feed_chunks),
            ("parser, line by line", _feed_lines),
        ]
        if name != "legacy":
            peers.append(("decode_line only (JSON)", _decode_only))
        else:
            peers.append(("json.loads + numpy (ROS reader)", _ros_style))
        for how, fn in peers:
            wall, cpu = _best(lambda fn=fn, lines=lines: fn(lines))
            rate = n / cpu
            ref = ref or rate
            rows.append(
                {
                    "lines": name,
                    "how": how,
                    "lines/s": f"{rate:,.0f}",
                    "us/line": f"{1e6 / rate:.1f}",
                    "wall lines/s": f"{n / wall:,.0f}",
                    "x target": f"{rate / TARGET:.2f}",
                    "x first row": f"{rate / ref:.2f}",
                }
            )
    print(
        f"Parser throughput, one core, {n} lines of 12 IMUs each, best of 7; rates "
        "from this thread's CPU time (wall-clock rate beside it: on a shared "
        "machine it also counts time other processes took):"
    )
    print_table(
        rows,
        [
            "lines",
            "how",
            "lines/s",
            "us/line",
            "wall lines/s",
            "x target",
            "x first row",
        ],
    )


def driver_table(seconds: float = 2.0) -> None:
    imu, hx = demo_streams(2000, rate_hz=100.0)
    rows = []
    for rate in (100.0, 1000.0, 5000.0):
        emu = BoardEmulator(imu=imu, hx711=hx, rate_hz=rate)
        with emu.serve_pty(), IMUBoard(emu.server.device_url("imu-board")) as board:
            board.read(timeout=2.0)
            c0, n0 = time.thread_time(), board.stats.received
            t0 = time.perf_counter()
            while time.perf_counter() - t0 < seconds:
                board.read(timeout=0.5)
            cpu, wall = time.thread_time() - c0, time.perf_counter() - t0
            got = board.stats.received - n0
            rows.append(
                {
                    "rate Hz": f"{rate:.0f}",
                    "frames": got,
                    "expected": round(rate * wall),
                    "dropped": board.stats.dropped,
                    "corrupt": board.stats.corrupt,
                    "driver CPU %": f"{100 * cpu / wall:.1f}",
                    "CPU us/frame": f"{1e6 * cpu / max(got, 1):.0f}",
                }
            )
    print(f"\nDriver loop over a pty, 12 IMUs per frame, v1, {seconds:.0f} s each:")
    print_table(
        rows,
        [
            "rate Hz",
            "frames",
            "expected",
            "dropped",
            "corrupt",
            "driver CPU %",
            "CPU us/frame",
        ],
    )
    print("(100 Hz is the real-time need; the faster rows show the headroom.)")


def fault_table(seconds: float = 3.0) -> None:
    """Frames/s of a 100 Hz board under each fault, over a pty, by iterating."""
    imu, hx = demo_streams(2000, rate_hz=100.0)
    rows = []
    cases = [
        ("none", "v1", {}),
        ("5 % of lines dropped", "v1", {"drop_rate": 0.05}),
        ("5 % corrupt (one byte)", "v1", {"corrupt_rate": 0.05}),
        ("5 % truncated", "v1", {"truncate_rate": 0.05}),
        ("5 % split in two", "v1", {"split_rate": 0.05}),
        ("sensor 5 not read", "v1", {"missing": [5]}),
        ("none", "legacy", {}),
        ("sensor 5 skipped by the firmware", "legacy", {"skip": 5}),
    ]
    for label, dialect, faults in cases:
        emu = BoardEmulator(imu=imu, hx711=hx, dialect=dialect, rate_hz=100.0, seed=1)
        if "skip" in faults:
            plain, key = emu.frame_line, b',"S%d":' % faults["skip"]

            def skipping(i, plain=plain, key=key):
                line = plain(i)
                start = line.index(key)
                return line[:start] + line[line.index(b"]", start) + 1 :]

            emu.frame_line = skipping
        with emu.serve_pty(), IMUBoard(emu.server.device_url("imu-board")) as board:
            board.read(timeout=2.0)
            for key, value in faults.items():
                if key == "missing":
                    emu.set_missing(value)
                elif key != "skip":
                    setattr(emu.faults, key, value)
            stats0 = board.stats.as_dict()
            n, valid, t0 = 0, 0, time.perf_counter()
            for frame in board:
                n += 1
                valid += int(frame.valid.sum())
                if time.perf_counter() - t0 >= seconds:
                    break
            wall = time.perf_counter() - t0
            stats = {k: v - stats0[k] for k, v in board.stats.as_dict().items()}
        rows.append(
            {
                "dialect": dialect,
                "fault": label,
                "frames/s": f"{n / wall:.1f}",
                "valid sensors": f"{valid / max(n, 1):.1f}",
                "dropped": stats["dropped"],
                "corrupt": stats["corrupt"],
                "partial": stats["partial"],
                "text": board.stats.text,
            }
        )
    print(f"\nThe board under faults (100 Hz, 12 IMUs, pty), {seconds:.0f} s each:")
    print_table(
        rows,
        [
            "dialect",
            "fault",
            "frames/s",
            "valid sensors",
            "dropped",
            "corrupt",
            "partial",
            "text",
        ],
    )
    print(
        "('text': the legacy firmware's boot banner, counted apart from corrupt lines)"
    )
    import tempfile
    from pathlib import Path

    link = Path(tempfile.mkdtemp()) / "board"
    emu = BoardEmulator(imu=imu, hx711=hx, rate_hz=100.0)
    with emu.serve_pty(link=link):
        board = IMUBoard(emu.server.device_url("imu-board"))
        recoveries = cable_pulls(emu, board.open())
    print(
        f"\nCable pulled for 0.5 s and plugged back (pty): first frame "
        f"{np.mean(recoveries):.2f} s after the replug on average (max "
        f"{np.max(recoveries):.2f} s, {len(recoveries)} pulls)"
    )


def main() -> None:
    pin_one_core()
    parser_table()
    driver_table()
    fault_table()


if __name__ == "__main__":
    main()
