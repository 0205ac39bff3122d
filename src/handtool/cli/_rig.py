"""The emulated rig: simulated sessions on the wire, read by the real drivers.

A :class:`EmulatedRig` plays one :func:`handtool.datasets.simulate_session`
through the glove board's and the Polaris's emulators, on one clock and a
real byte stream (pyserial URL, pty or TCP); the production drivers read it,
in this process or in another (``handtool emulate rig``). Everything the
commands do with hardware they can do here without any.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Sequence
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


def _serve(emulator: Any, transport: str, **options: Any) -> Any:
    if transport not in TRANSPORTS:
        raise ValueError(
            f"--transport {transport!r}: choose one of {list(TRANSPORTS)!r}."
        )
    return emulator.serve(transport, **options)


class EmulatedRig:
    """One simulated surgeon's session on the glove board's and the Polaris's emulators.

    Both emulators play the same :func:`~handtool.datasets.simulate_session`
    on one clock, the board's frame count (the tracker reports the pose due
    at that moment whenever it is polled), so whatever reads them, in this
    process or another, gets glove and tracker in step. :meth:`serve` puts
    them on byte streams and returns their device URLs (what ``handtool
    emulate rig`` prints); :meth:`open` also opens the production
    :class:`~handtool.devices.imu_board.IMUBoard` and
    :class:`~handtool.devices.polaris.Polaris` drivers on them (``record
    --simulate``, ``teleop --simulate``, ``calibrate --simulate``, the
    demo), the board's playback starting again when the tracker starts
    tracking, as a session starts on a real rig.

    With ``bench=True`` the emulated operator follows a lab's routine:
    calibrate first, then operate. Until the tracker first tracks, the
    operator is at the bench: whenever a program opens the glove board, the
    gloved hand lies flat and still (the static pose) while the other hand
    sets the needle holder's jaw to each gauge-block angle in turn, holding
    each ``hold_s`` seconds. That is what a hands-free ``handtool calibrate
    jaw`` or ``calibrate pose`` waits for, and it is all the rig knows of
    them: it sees a client open the board, nothing else. At the end of the
    routine the surgeon picks the instrument up and the session plays on.
    Once the tracker tracks (``handtool record`` starts it), the surgeon
    operates: the session plays, on every later connection too.

    Parameters
    ----------
    session : SimulatedSession
        What the emulators play (its ``imu``, ``hx711`` and ``polaris``
        streams; with ``bench``, a static pose at its start).
    transport : {"pyserial", "pty", "tcp"}, default="pyserial"
        The byte stream of the tracker, and of the board unless
        ``board_transport`` says otherwise.
    board_transport : {"pyserial", "pty", "tcp"}, optional
    tracker : bool, default=True
        Also emulate the Polaris (``False``: the glove board alone).
    loop : bool, default=False
        Play the session again at its end.
    bench : bool, default=False
        Play the bench routine whenever a client opens the board, until
        the tracker first tracks.
    angles : sequence of float, default=(0, 10, 20, 30)
        The operator's gauge blocks, in the order a calibration asks for them.
    hold_s : float, default=3.0
        How long the operator holds each angle (a calibration waits 2 s).
    flat_s : float, default=4.0
        How long the hand lies flat, jaw at ``angles[0]``, before the first
        change of angle.
    seed : int, default=0
        Seed of the gauge noise during the routine.
    """

    def __init__(
        self,
        session: Any,
        *,
        transport: str = "pyserial",
        board_transport: str | None = None,
        tracker: bool = True,
        loop: bool = False,
        bench: bool = False,
        angles: Sequence[float] = (0.0, 10.0, 20.0, 30.0),
        hold_s: float = 3.0,
        flat_s: float = 4.0,
        seed: int = 0,
    ) -> None:
        from ..devices.imu_board import BoardEmulator
        from ..devices.polaris import PolarisEmulator

        streams = session.streams
        imu = streams["imu"]
        self.session = session
        self.transport = transport
        self.board_transport = board_transport or transport
        self.loop = loop
        self.board_emulator = BoardEmulator(
            imu=imu,
            hx711=streams.get("hx711"),
            loop=loop,
            boot_on_connect=False,  # the rig's clock runs from when it is served
            overlay=self._bench if bench else None,
        )
        self._n = len(imu)
        self._rate = self.board_emulator.rate_hz
        self.polaris_emulator = (
            PolarisEmulator.from_session(session, loop=loop, clock=self.session_time)
            if tracker
            else None
        )
        if bench:
            q = np.asarray(imu["quaternion"], dtype=np.float64)
            still = imu.t < session.truth.static_pose_s - 0.1
            still &= np.asarray(imu["valid"], dtype=bool).all(axis=1)
            if still.sum() < 10:
                raise ValueError(
                    "the session has no static pose to lie flat in; simulate it "
                    "with static_pose_s of a second or more."
                )
            self._flat = q[still]
            self._gauge = session.truth.jaw_gauge
            self._routine = _bench_routine(angles, hold_s=hold_s, flat_s=flat_s)
            self._noise = np.random.default_rng([seed, 13]).normal(
                0.0, max(float(self._gauge.noise_counts), 1.0), 4096
            )
        self._connects = 0
        self._operating = False
        self._bench_from: int | None = None
        self.bench_routines = 0
        #: The production drivers, once :meth:`open` opened them.
        self.board: Any = None
        self.polaris: Any = None
        self._urls: tuple[str, str | None] | None = None
        self._stack = contextlib.ExitStack()

    def session_time(self) -> float:
        """Seconds into the session now (the board's frame count)."""
        sent = self.board_emulator.sent
        i = sent % self._n if self.loop else min(sent, self._n - 1)
        return i / self._rate

    def _bench(self, i: int) -> tuple[Any, float] | None:
        """The board's overlay: the bench routine after a client opens the board."""
        self._operating |= self.polaris_emulator is not None and (
            self.polaris_emulator.tracking
        )
        connects = self.board_emulator.counters["connects"]
        if connects != self._connects:
            self._connects = connects
            if not self._operating:
                self._bench_from = i
                self.bench_routines += 1
        if self._bench_from is None:
            return None
        t = (i - self._bench_from) / self._rate
        times, angles = self._routine
        if self._operating or t > times[-1]:
            self._bench_from = None  # the surgeon picks the instrument up
            return None
        angle = float(np.interp(t, times, angles))
        k = i - self._bench_from
        flat = self._flat[k % len(self._flat)]
        counts = float(self._gauge.counts(angle)) + self._noise[k % len(self._noise)]
        return flat, counts

    def serve(
        self, transport: str | None = None, **options: Any
    ) -> tuple[str, str | None]:
        """Serve the emulators; returns the two device URLs, ``(board, tracker)``.

        ``transport`` (default: the rig's) and ``options`` (a TCP ``port``...)
        are the tracker's. Its URL names its tool definitions
        (``?tools=emulated``); ``None`` without a tracker.
        """
        if self._urls is not None:
            return self._urls
        try:
            board = _serve(self.board_emulator, self.board_transport)
            self._stack.enter_context(board)
            tracker_url = None
            if self.polaris_emulator is not None:
                tracker = _serve(
                    self.polaris_emulator, transport or self.transport, **options
                )
                self._stack.enter_context(tracker)
                tracker_url = tracker.device_url("polaris") + "?tools=emulated"
        except BaseException:
            self.close()
            raise
        self._urls = (board.device_url("imu-board"), tracker_url)
        return self._urls

    def open(self) -> tuple[Any, Any]:
        """Serve the emulators and open the drivers; returns ``(board, polaris)``.

        ``polaris`` is ``None`` without a tracker.
        """
        from ..devices.imu_board import IMUBoard
        from ..devices.polaris import Polaris, emulated_tools

        try:
            board_url, tracker_url = self.serve()
            if tracker_url is not None:
                # the served URL itself: a pyserial URL keeps a query as its own
                url = tracker_url.removesuffix("?tools=emulated")
                self.polaris = Polaris(url, tools=emulated_tools(), init_delay=0.0)
                self._stack.callback(self.polaris.close)
                self.polaris.open()  # the tracker tracks from its TSTART
                self.board_emulator.restart()  # and the session plays from its start
            self.board = IMUBoard(board_url)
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
        """Close the drivers and stop the emulators. Safe to call twice."""
        self._stack.close()
        self._urls = None

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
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


def _bench_routine(
    angles: Sequence[float], *, hold_s: float, flat_s: float, move_s: float = 0.5
) -> tuple[Any, Any]:
    """Times and jaw angles of the bench routine, for :func:`numpy.interp`."""
    angles = [float(a) for a in angles]
    if len(angles) < 2 or hold_s <= 0 or flat_s <= 0:
        raise ValueError(
            f"the bench routine needs two angles or more and positive holds; got "
            f"angles {angles!r}, hold {hold_s!r} s, flat {flat_s!r} s."
        )
    times, values = [0.0, flat_s], [angles[0], angles[0]]
    for a in angles[1:]:
        times += [times[-1] + move_s, times[-1] + move_s + hold_s]
        values += [a, a]
    times.append(times[-1] + move_s)
    values.append(angles[0])
    return np.array(times), np.array(values)
