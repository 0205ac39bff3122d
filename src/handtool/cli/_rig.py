"""The emulated rig: simulated sessions on the wire, read by the real drivers.

A :class:`EmulatedRig` plays one :func:`handtool.datasets.simulate_session`
through the glove board's and the Polaris's emulators, on a real byte stream
(pyserial URL, pty or TCP); the production drivers read it. Everything the
commands do with hardware they can do here without any.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Sequence
from types import TracebackType
from typing import Any, Self

import numpy as np

__all__ = [
    "TRANSPORTS",
    "EmulatedRig",
    "emulated_jaw_calibration",
    "instrument_gauge",
    "surgeon_pool",
]

TRANSPORTS = ("pyserial", "pty", "tcp")
#: The tools the emulated Polaris tracks (the simulator's marker names).
TOOL_NAMES = ("wrist", "tool")


def surgeon_pool(n: int, seed: int) -> list[Any]:
    """``n`` simulated surgeons, the same for the same seed."""
    from ..datasets import Surgeon

    rng = np.random.default_rng([seed, 7])
    return [
        Surgeon.random(g, name=f"surgeon{chr(65 + k)}")
        for k, g in enumerate(rng.spawn(n))
    ]


def instrument_gauge(seed: int) -> Any:
    """The strain-gauge bridge of the one simulated needle holder."""
    from ..datasets import JawGauge

    rng = np.random.default_rng([seed, 11])
    return JawGauge(
        offset=float(rng.uniform(-200_000.0, 200_000.0)),
        gain=float(rng.choice([-1.0, 1.0]) * rng.uniform(2000.0, 3200.0)),
        nonlinearity=float(rng.uniform(-0.06, 0.06)),
        noise_counts=25.0,
    )


def _serve(emulator: Any, transport: str) -> Any:
    if transport not in TRANSPORTS:
        raise ValueError(
            f"--transport {transport!r}: choose one of {list(TRANSPORTS)!r}."
        )
    return emulator.serve(transport)


def synthetic_tools() -> dict[str, bytes]:
    """Tool definitions (.rom images) the emulated Polaris recognises by name."""
    from ..devices.polaris import synthetic_rom

    return {name: synthetic_rom(name) for name in TOOL_NAMES}


class EmulatedRig:
    """A simulated session played by the board and Polaris emulators.

    :meth:`open` serves both emulators, opens the real
    :class:`~handtool.devices.polaris.Polaris` driver (the tracker's
    playback starts at its TSTART), restarts the board emulator's playback
    at once and opens the real :class:`~handtool.devices.imu_board.IMUBoard`,
    so both streams start together, as in a real session.

    Parameters
    ----------
    session : SimulatedSession
        What the emulators play (its ``imu``, ``hx711`` and ``polaris`` streams).
    transport : {"pyserial", "pty", "tcp"}, default="pyserial"
    tracker : bool, default=True
        Also emulate the Polaris (``False``: the glove board alone).
    loop : bool, default=False
        Play the session again at its end.
    """

    def __init__(
        self,
        session: Any,
        *,
        transport: str = "pyserial",
        tracker: bool = True,
        loop: bool = False,
    ) -> None:
        self.session = session
        self.transport = transport
        self.tracker = tracker
        self.loop = loop
        self.board: Any = None
        self.polaris: Any = None
        self._servers: list[Any] = []
        self._stack = contextlib.ExitStack()

    def open(self) -> tuple[Any, Any]:
        """Serve the emulators and open the drivers; returns ``(board, polaris)``.

        ``polaris`` is ``None`` without a tracker.
        """
        from ..devices.imu_board import BoardEmulator, IMUBoard
        from ..devices.polaris import Polaris, PolarisEmulator

        try:
            streams = self.session.streams
            emu_b = BoardEmulator(
                imu=streams["imu"], hx711=streams.get("hx711"), loop=self.loop
            )
            board_server = _serve(emu_b, self.transport)
            self._stack.enter_context(board_server)
            if self.tracker:
                emu = PolarisEmulator.from_session(self.session, loop=self.loop)
                server = _serve(emu, self.transport)
                self._stack.enter_context(server)
                self.polaris = Polaris(
                    server.device_url("polaris"),
                    tools=synthetic_tools(),
                    init_delay=0.0,
                )
                self._stack.callback(self.polaris.close)
                self.polaris.open()  # the tracker's playback starts at TSTART
                emu_b.restart()  # and the board's now, from the session's start
            self.board = IMUBoard(board_server.device_url("imu-board"))
            self._stack.callback(self.board.close)
            self.board.open()
        except BaseException:
            self.close()
            raise
        return self.board, self.polaris

    @property
    def urls(self) -> dict[str, str]:
        """Device URLs of the open drivers."""
        out = {}
        if self.board is not None:
            out["board"] = str(self.board.url.raw)
        if self.polaris is not None:
            out["tracker"] = str(self.polaris.url.raw)
        return out

    def close(self) -> None:
        """Close the drivers and stop the emulators."""
        self._stack.close()

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def _constant_hx711(
    level: float, noise: float, *, n: int = 400, start: int = 0, seed: int = 0
) -> Any:
    from ..timeseries import Stream

    t = 1_000_000 + np.arange(n) * 12_500  # 80 Hz on the board clock
    counts = np.round(level + np.random.default_rng(seed).normal(0.0, noise, n))
    return Stream(
        "hx711",
        host_ns=t * 1000,
        counter=start + np.arange(n),
        fields={"counts": counts.astype(np.int32), "device_time_us": t},
        units={"counts": "counts", "device_time_us": "us"},
    )


def _still_imu(n: int = 400) -> Any:
    from ..devices.imu_board import demo_streams

    imu, _ = demo_streams(n)
    q = np.repeat(imu["quaternion"][:1], n, axis=0)
    imu.fields["quaternion"] = q
    return imu


def emulated_jaw_calibration(
    gauge: Any,
    *,
    angles: Sequence[float] = (0.0, 10.0, 20.0, 30.0),
    n_samples: int = 40,
    transport: str = "pyserial",
    say: Any = None,
) -> Any:
    """Calibrate the simulated needle holder through the emulated board.

    The operator's part is played by the emulator: at each prompt the jaw
    is set to the next gauge-block angle (the bridge's counts change); the
    real driver and :func:`handtool.calibration.calibrate_jaw` do the rest.
    """
    from ..calibration import calibrate_jaw
    from ..devices.imu_board import BoardEmulator, IMUBoard

    angles = [float(a) for a in angles]
    emu = BoardEmulator(
        imu=_still_imu(),
        hx711=_constant_hx711(float(gauge.counts(angles[0])), gauge.noise_counts),
        rate_hz=1000.0,
    )
    asked: list[str] = []

    def operator(message: str) -> None:
        angle = angles[len(asked)]
        asked.append(message)
        if say is not None:
            say(f"  {message.split(',')[0]} (the emulated operator sets {angle:g} deg)")
        emu.set_streams(
            hx711=_constant_hx711(
                float(gauge.counts(angle)),
                gauge.noise_counts,
                start=10_000 * len(asked),
                seed=len(asked),
            )
        )
        time.sleep(0.02)

    with (
        _serve(emu, transport) as _address,
        IMUBoard(emu.server.device_url("imu-board")) as board,
    ):
        return calibrate_jaw(board, angles, n_samples=n_samples, prompt=operator)
