"""Shared helpers for the benchmarks."""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable

import numpy as np


def pin_one_core() -> None:
    """Run on one CPU core and one torch thread, as the targets are stated."""
    with contextlib.suppress(AttributeError, OSError):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


def timings_us(
    fn: Callable[[], object], *, repeat: int, warmup: int = 50
) -> np.ndarray:
    """Per-call wall times of ``fn`` in microseconds."""
    for _ in range(warmup):
        fn()
    out = np.empty(repeat)
    clock = time.perf_counter_ns
    for i in range(repeat):
        t0 = clock()
        fn()
        out[i] = (clock() - t0) / 1e3
    return out


def print_table(rows: list[dict[str, object]], columns: list[str]) -> None:
    """Print rows as an aligned plain-text table."""
    cells = [[str(r.get(c, "")) for c in columns] for r in rows]
    widths = [
        max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(columns)
    ]
    print("  ".join(c.ljust(w) for c, w in zip(columns, widths, strict=True)))
    for row in cells:
        print("  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)))


def cable_pulls(emu, device, *, pulls: int = 3, out_s: float = 0.5) -> list[float]:
    """Pull the emulator's cable ``pulls`` times for ``out_s`` seconds while
    ``device`` is iterated in another thread; seconds from each replug to
    the next frame. ``device`` is open; it is closed at the end."""
    import threading

    got = threading.Event()

    def consume() -> None:
        for _ in device:
            got.set()

    threading.Thread(target=consume, daemon=True).start()
    recoveries = []
    for _ in range(pulls):
        got.wait(5)
        emu.disconnect(hold=True)
        time.sleep(out_s)  # the cable stays out
        got.clear()
        t0 = time.perf_counter()
        emu.reconnect()
        got.wait(10)
        recoveries.append(time.perf_counter() - t0)
    device.close()
    return recoveries
