"""Shared helpers for the benchmarks."""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable
from typing import Any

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


def plain_torch_fit(
    X: np.ndarray,
    y: np.ndarray,
    *,
    epochs: int,
    seed: int = 0,
    batch: int = 32,
    record_loss: bool = False,
    init: dict[str, np.ndarray] | None = None,
    order_seed: int | None = None,
) -> tuple[Any, float]:
    """The study's 2 x 20 net in a plain eager torch loop, the peer of the fits.

    The tightest idiomatic loop: the tensors held once, mini-batches sliced
    from a fresh permutation each epoch (the last, partial batch kept),
    ``zero_grad / forward / MSE / backward / step`` with fused Adam (lr
    1e-3). With ``record_loss``, also ``loss.item()`` per batch, as skorch
    records it. Returns the trained net and the final epoch's mean training
    loss (NaN without ``record_loss``).

    By default ``seed`` draws torch's default initialisation and a
    ``torch.randperm`` order. For a paired comparison with handtool's
    kernel, ``init`` (a state dict named as handtool's ``MLP``,
    ``layers.<i>.weight``) replaces the initialisation and ``order_seed``
    draws each epoch's order as the kernel does
    (``numpy.random.default_rng(order_seed).permutation``).
    """
    import torch
    from torch import nn

    torch.manual_seed(seed)
    net = nn.Sequential(
        nn.Linear(X.shape[1], 20),
        nn.ReLU(),
        nn.Linear(20, 20),
        nn.ReLU(),
        nn.Linear(20, y.shape[1]),
    )
    if init is not None:
        net.load_state_dict(
            {k.removeprefix("layers."): torch.as_tensor(v) for k, v in init.items()}
        )
    try:
        opt = torch.optim.Adam(net.parameters(), lr=1e-3, fused=True)
    except (RuntimeError, TypeError):
        opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    loss_fn = nn.MSELoss()
    Xt = torch.from_numpy(X.astype(np.float32))
    yt = torch.from_numpy(y.astype(np.float32))
    gen = torch.Generator().manual_seed(seed)
    rng = None if order_seed is None else np.random.default_rng(order_seed)
    n = len(Xt)
    last = float("nan")
    for _ in range(epochs):
        if rng is None:
            order = torch.randperm(n, generator=gen)
        else:
            order = torch.from_numpy(rng.permutation(n))
        total = 0.0
        for start in range(0, n, batch):
            idx = order[start : start + batch]
            opt.zero_grad()
            loss = loss_fn(net(Xt[idx]), yt[idx])
            loss.backward()
            opt.step()
            if record_loss:
                total += loss.item() * len(idx)
        if record_loss:
            last = total / n
    return net, last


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
