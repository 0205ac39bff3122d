"""Emulated devices for the examples' ``--simulate`` mode.

A simulated surgeon's session (:func:`handtool.datasets.simulate_session`)
is played by the glove board's and the Polaris's wire-level emulators, served
in process as pyserial URLs; the examples then open them with the same
drivers and URLs they use for real devices. Only public handtool API.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from handtool.datasets import simulate_session
from handtool.devices.imu_board import BoardEmulator
from handtool.devices.polaris import PolarisEmulator, synthetic_rom


@dataclass
class EmulatedRig:
    """Where the emulated devices are, and what they play."""

    session: Any
    board_url: str
    tracker_url: str | None
    tools: dict[str, bytes]
    board: BoardEmulator


@contextlib.contextmanager
def emulated_rig(
    seconds: float = 30.0, *, seed: int = 0, tracker: bool = True, **simulation: Any
) -> Iterator[EmulatedRig]:
    """Serve a simulated session on emulated devices; yields their URLs."""
    session = simulate_session(duration_s=seconds, random_state=seed, **simulation)
    with contextlib.ExitStack() as stack:
        tracker_url = None
        if tracker:
            polaris = PolarisEmulator.from_session(session)
            stack.enter_context(polaris.serve_pyserial())
            tracker_url = polaris.server.device_url("polaris")
        board = BoardEmulator(
            imu=session.streams["imu"], hx711=session.streams["hx711"]
        )
        stack.enter_context(board.serve_pyserial())
        yield EmulatedRig(
            session=session,
            board_url=board.server.device_url("imu-board"),
            tracker_url=tracker_url,
            tools={"wrist": synthetic_rom("wrist"), "tool": synthetic_rom("tool")},
            board=board,
        )


def tools_option(text: str | None) -> dict[str, str] | None:
    """``wrist=wrist.rom,tool=tool.rom`` -> ``{"wrist": "wrist.rom", ...}``."""
    if not text:
        return None
    return dict(part.split("=", 1) for part in text.split(","))
