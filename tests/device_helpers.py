"""Helpers for the tests that read the glove board's emulator through a driver."""

from __future__ import annotations

import time


def wait_for_lines(emu, n: int, timeout: float = 5.0) -> None:
    """Until the board emulator has sent ``n`` more lines.

    On a busy machine a sleep says little about how many lines arrived; the
    emulator's own count does.
    """
    target, deadline = emu.sent + n, time.monotonic() + timeout
    while emu.sent < target and time.monotonic() < deadline:
        time.sleep(0.005)
    assert emu.sent >= target, f"the emulator sent {emu.sent} lines, not {target}"
