"""Helpers for the tests that read the glove board's emulator through a driver."""

from __future__ import annotations

import threading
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


def close_while_iterating(device, n: int) -> tuple[list, list, bool]:
    """Iterate ``device`` in another thread, close it from this one after
    ``n`` frames; return the frames, the errors the iteration raised and
    whether the reader thread is still alive."""
    frames: list = []
    errors: list = []

    def consume():
        try:
            frames.extend(device)
        except Exception as err:  # the failure the callers test for
            errors.append(err)

    reader = threading.Thread(target=consume, daemon=True)
    reader.start()
    deadline = time.monotonic() + 5
    while len(frames) < n and time.monotonic() < deadline:
        time.sleep(0.005)
    device.close()
    reader.join(5)
    return frames, errors, reader.is_alive()
