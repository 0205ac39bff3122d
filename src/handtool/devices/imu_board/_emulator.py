"""The glove board's emulator: streams recorded or simulated motion on the wire."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from ...timeseries import Stream
from .._emulation import Emulator
from ._codec import (
    LEGACY_MISSING,
    encode_legacy_calibration,
    encode_legacy_frame,
    encode_v1_frame,
    encode_v1_info,
)

__all__ = ["LEGACY_BANNER", "BoardEmulator", "demo_streams"]

#: What the emulated legacy firmware prints at boot, before its first frame:
#: plain text lines (the driver counts them in ``stats.text``, not as corrupt).
LEGACY_BANNER: tuple[str, ...] = (
    "Glove IMU board starting",
    "I2C mux TCA9548A at 0x70: ok",
    "Serial 230400 baud",
    *(
        line
        for i in range(12)
        for line in (
            f"Sensor {i}: mux channel {i // 2}, address 0x{0x28 + i % 2:02X}",
            f"Sensor {i}: BNO055 detected",
            f"Sensor {i}: mode IMU",
            f"Sensor {i}: ready",
        )
    ),
)


def demo_streams(
    n_frames: int = 1000,
    *,
    rate_hz: float = 100.0,
    hx711_rate_hz: float = 80.0,
    n_sensors: int = 12,
    amplitude_deg: float = 25.0,
    seed: int = 0,
) -> tuple[Stream, Stream]:
    """Small smooth motion for the emulator when no session is given.

    Each sensor turns slowly about its own axis; the HX711 follows a slow
    jaw-like wave with tens of counts of noise, on its own clock.

    Parameters
    ----------
    n_frames : int, default=1000
        IMU samples.
    rate_hz : float, default=100.0
        IMU sample rate.
    hx711_rate_hz : float, default=80.0
        HX711 sample rate (10 or 80 on the real chip).
    n_sensors : int, default=12
    amplitude_deg : float, default=25.0
        How far each sensor turns to either side; 0 holds the glove still.
    seed : int, default=0

    Returns
    -------
    imu, hx711 : Stream
        ``imu`` with fields ``quaternion`` (n, n_sensors, 4) w-first,
        ``calibration`` (n, n_sensors, 4) uint8, ``valid`` (n, n_sensors)
        and ``device_time_us``; ``hx711`` with ``counts`` and
        ``device_time_us``; counters from 0.

    Examples
    --------
    >>> imu, hx = demo_streams(100)
    >>> imu["quaternion"].shape, len(hx)
    ((100, 12, 4), 80)
    """
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames) / rate_hz
    axes = rng.normal(size=(n_sensors, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    base = Rotation.random(n_sensors, random_state=seed)
    angle = np.radians(amplitude_deg) * np.sin(
        2 * np.pi * 0.3 * t[:, None] + rng.uniform(0, 6, n_sensors)
    )
    rot = Rotation.from_rotvec((angle[..., None] * axes).reshape(-1, 3))
    q = (rot * Rotation.concatenate([base] * n_frames)).as_quat(scalar_first=True)
    q = q.reshape(n_frames, n_sensors, 4)
    time_us = np.round(t * 1e6).astype(np.int64) + 1_000_000
    imu = Stream(
        name="imu",
        host_ns=time_us * 1000,
        counter=np.arange(n_frames),
        fields={
            "quaternion": q,
            "calibration": np.full((n_frames, n_sensors, 4), 3, dtype=np.uint8),
            "valid": np.ones((n_frames, n_sensors), dtype=bool),
            "device_time_us": time_us,
        },
        units={
            "quaternion": "1",
            "calibration": "1",
            "valid": "1",
            "device_time_us": "us",
        },
        meta={"rate_hz": rate_hz, "source": "demo_streams"},
    )
    n_hx = int(n_frames * hx711_rate_hz / rate_hz)
    t_hx = np.arange(n_hx) / hx711_rate_hz
    counts = 150_000 + 60_000 * np.sin(2 * np.pi * 0.2 * t_hx) + rng.normal(0, 30, n_hx)
    hx_us = np.round(t_hx * 1e6).astype(np.int64) + 1_000_000 + 3_000
    hx711 = Stream(
        name="hx711",
        host_ns=hx_us * 1000,
        counter=np.arange(n_hx),
        fields={"counts": np.round(counts).astype(np.int32), "device_time_us": hx_us},
        units={"counts": "counts", "device_time_us": "us"},
        meta={"rate_hz": hx711_rate_hz, "source": "demo_streams"},
    )
    return imu, hx711


class BoardEmulator(Emulator):
    """The glove board's far side: streams frames in either dialect.

    It plays an ``imu`` stream (and an ``hx711`` stream on the same board
    clock) at ``rate_hz``, frame ``i`` at ``i / rate_hz`` seconds after
    serving starts, whether a client listens or not (frames sent with no
    client are lost, as on a real board, and the driver sees the gap in the
    sequence). Serve it with ``serve_pty()``, ``serve_tcp()`` or
    ``serve_pyserial()`` (see :class:`handtool.devices.Emulator`).

    Parameters
    ----------
    imu : Stream, optional
        Fields ``quaternion`` (n, n_sensors, 4) **w-first**, ``valid``
        (n, n_sensors), ``device_time_us`` (n,) and optionally
        ``calibration`` (n, n_sensors, 4) uint8 levels; its ``counter`` is
        the board sequence. Default: :func:`demo_streams`.
    hx711 : Stream, optional
        Fields ``counts`` and ``device_time_us`` (board clock); its
        ``counter`` is the HX711 sample counter. Each frame carries the
        latest sample at or before its time. Default: the demo's, or none
        when ``imu`` is given alone.
    dialect : {"v1", "legacy"}, default="v1"
    rate_hz : float, optional
        Frames per second; default: the stream's own rate.
    loop : bool, default=True
        Start the streams again at their end (sequence and clock keep
        increasing); otherwise stop sending after the last frame.
    firmware : str, default="handtool-emulator 1.0"
        Reported in v1 info lines.
    legacy_calibration_every : int, default=3
        Legacy: one ``{"C<i>": ...}`` line (sensors in turn) after every
        this many frames.
    legacy_buffer : int or None, default=None
        Legacy: cut every frame line to this many bytes, newline included,
        as the original firmware's 300-byte buffer did.
    banner : sequence of str, optional
        Text lines printed at boot (and after :meth:`restart`), before the
        first frame. Default: :data:`LEGACY_BANNER` for the legacy dialect,
        none for v1 (whose board announces itself with its info line).
    seed : int or None, default=None
        Seed of the fault generator and of garbage bytes.
    boot_on_connect : bool, default=True
        Boot (banner, then frame 0) when the first client connects, as a
        board powered by its USB port; False: at the first tick once
        served, whether anyone reads or not (an emulated rig's clock).
    overlay : callable, optional
        Called with each frame's index before it is sent; returns ``None``
        to send the stream's frame, or ``(quaternion, counts)`` to send
        these instead, on the same sequence and clock: ``quaternion`` of
        shape (n_sensors, 4) w-first (every sensor valid), ``counts`` the
        HX711 reading (``None`` keeps the stream's). An emulated operator
        uses it for what is not in the stream, such as a calibration.

    Fault injection: :meth:`inject_garbage` and :attr:`garbage_rate` (random
    bytes before a line), :meth:`set_missing` (sensors not read),
    :meth:`restart` (a reboot), ``disconnect(hold=...)``/``reconnect()``
    (unplugging), and the base class's :attr:`faults` on every line: dropped,
    corrupted (one byte flipped), split into pieces, truncated, delayed.

    Attributes
    ----------
    missing : set of int
        Sensors reported as not read (legacy ``[0,0,0,10000]``, v1 zeros).
    garbage_rate : float
        Probability per frame of a burst of random bytes before it.
    sent : int
        Frames sent so far (including those no client received).

    Examples
    --------
    >>> from handtool.devices.imu_board import IMUBoard
    >>> emu = BoardEmulator(rate_hz=200.0)
    >>> with emu.serve_pyserial() as address:
    ...     with IMUBoard(f"imu-board+pyserial://{address}") as board:
    ...         frame = board.read(timeout=2.0)
    >>> frame.dialect, frame.quaternions.shape, bool(frame.valid.all())
    ('v1', (12, 4), True)
    """

    name = "imu-board"

    def __init__(
        self,
        *,
        imu: Stream | None = None,
        hx711: Stream | None = None,
        dialect: str = "v1",
        rate_hz: float | None = None,
        loop: bool = True,
        firmware: str = "handtool-emulator 1.0",
        legacy_calibration_every: int = 3,
        legacy_buffer: int | None = None,
        banner: Iterable[str] | None = None,
        seed: int | None = None,
        boot_on_connect: bool = True,
        overlay: Callable[[int], tuple[Any, float | None] | None] | None = None,
    ) -> None:
        super().__init__(seed=seed)
        self.boot_on_connect = bool(boot_on_connect)
        if overlay is not None and not callable(overlay):
            raise ValueError(f"overlay must be a callable or None, got {overlay!r}.")
        self.overlay = overlay
        if dialect not in ("v1", "legacy"):
            raise ValueError(f"dialect={dialect!r} must be 'v1' or 'legacy'.")
        if imu is None:
            imu, demo_hx = demo_streams()
            hx711 = demo_hx if hx711 is None else hx711
        self._set_streams(imu, hx711)
        if rate_hz is None:
            rate_hz = self._stream_rate()
        if not (isinstance(rate_hz, int | float) and 0 < rate_hz <= 10_000):
            raise ValueError(f"rate_hz={rate_hz!r} must be a number in (0, 10000].")
        if legacy_buffer is not None and not legacy_buffer >= 16:
            raise ValueError(f"legacy_buffer={legacy_buffer!r} must be None or >= 16.")
        self.dialect = dialect
        self.rate_hz = float(rate_hz)
        self.loop = bool(loop)
        self.firmware = firmware
        self.legacy_calibration_every = int(legacy_calibration_every)
        self.legacy_buffer = legacy_buffer
        if banner is None:
            banner = LEGACY_BANNER if dialect == "legacy" else ()
        self.banner = tuple(str(line) for line in banner)
        # A line leaves at the first tick after it is due: ticks of 2.5 ms
        # at most keep it within that of the board's clock, as a board's
        # timer would (10 ms ticks held a 100 Hz line back by a steady
        # phase, and a late tick sent the next one early against it).
        self.tick_interval = min(1.0 / self.rate_hz, 0.0025)
        self.missing: set[int] = set()
        self.garbage_rate = 0.0
        self.sent = 0
        self._t0_ns: int | None = None
        self._garbage: list[bytes] = []
        self._cal_next = 0
        self._rx = b""

    # ---------------------------------------------------------- streams
    def _set_streams(self, imu: Stream, hx711: Stream | None) -> None:
        for key in ("quaternion", "valid", "device_time_us"):
            if key not in imu:
                raise ValueError(
                    f"imu stream needs a {key!r} field; it has {sorted(imu.fields)!r}."
                )
        q = np.asarray(imu["quaternion"], dtype=np.float64)
        if q.ndim != 3 or q.shape[2] != 4 or len(imu) < 1:
            raise ValueError(
                f"imu 'quaternion' must have shape (n, n_sensors, 4) w-first, got {q.shape!r}."
            )
        n, n_sensors = q.shape[:2]
        valid = np.asarray(imu["valid"], dtype=bool) & np.isfinite(q).all(axis=2)
        qi = np.zeros((n, n_sensors, 4), dtype=np.int64)
        qi[valid] = np.clip(np.round(np.nan_to_num(q[valid]) * 16384.0), -32768, 32767)
        if "calibration" in imu:
            lv = np.asarray(imu["calibration"], dtype=np.int64) & 3
            raw = (lv[..., 0] << 6) | (lv[..., 1] << 4) | (lv[..., 2] << 2) | lv[..., 3]
        else:
            raw = np.full((n, n_sensors), 255, dtype=np.int64)
        self.n_sensors = n_sensors
        self._q14 = qi
        self._legacy_q = np.clip(np.round(np.nan_to_num(q) * 10000.0), -32768, 32767)
        self._legacy_q = self._legacy_q.astype(np.int64)[:, :, [1, 2, 3, 0]]
        self._valid = valid
        self._cal_raw = raw
        self._cal_levels = np.stack([(raw >> s) & 3 for s in (6, 4, 2, 0)], axis=-1)
        self._seq = np.asarray(imu.counter, dtype=np.int64)
        self._t_us = np.asarray(imu["device_time_us"], dtype=np.int64)
        step = int(np.median(np.diff(self._t_us))) if n > 1 else 10_000
        self._period_us = int(self._t_us[-1] - self._t_us[0]) + step
        self._seq_span = int(self._seq[-1] - self._seq[0]) + 1
        if hx711 is not None and len(hx711):
            self._hx_counts = np.asarray(hx711["counts"], dtype=np.int64)
            self._hx_t = np.asarray(hx711["device_time_us"], dtype=np.int64)
            self._hx_n = np.asarray(hx711.counter, dtype=np.int64)
            self._hx_span = int(self._hx_n[-1] - self._hx_n[0]) + 1
        else:
            self._hx_counts = None
        self.imu, self.hx711 = imu, hx711

    def _stream_rate(self) -> float:
        rate = self.imu.meta.get("rate_hz")
        if rate:
            return float(rate)
        if len(self._t_us) > 1:
            return 1e6 / float(np.median(np.diff(self._t_us)))
        return 100.0

    def set_streams(
        self, *, imu: Stream | None = None, hx711: Stream | None = None
    ) -> None:
        """Play other streams from the next frame on (``None`` keeps the current one).

        The board's frame count carries on; an HX711 stream whose counter
        goes backwards looks to the driver like a reset HX711 counter.
        """
        with self.lock:
            self._set_streams(
                self.imu if imu is None else imu, self.hx711 if hx711 is None else hx711
            )

    # ------------------------------------------------------------ faults
    def inject_garbage(self, data: bytes | None = None, *, n_bytes: int = 32) -> None:
        """Send bytes (random ones by default) before the next frame line."""
        if data is None:
            data = bytes(self.faults.rng.randrange(256) for _ in range(n_bytes))
        with self.lock:
            self._garbage.append(bytes(data))

    def set_missing(self, sensors: Iterable[int]) -> None:
        """Report these sensors as not read from now on (empty: none)."""
        sensors = {int(s) for s in sensors}
        bad = sorted(s for s in sensors if not 0 <= s < self.n_sensors)
        if bad:
            raise ValueError(f"sensors {bad!r} are not in [0, {self.n_sensors}).")
        with self.lock:
            self.missing = sensors

    def restart(self) -> None:
        """Reboot the board: sequence and clock start again from the stream's start."""
        with self.lock:
            self._t0_ns = None
            self.sent = 0

    # -------------------------------------------------------------- hooks
    def on_bytes(self, data: bytes) -> None:
        self._rx = (self._rx + data)[-256:]
        while b"\n" in self._rx:
            line, self._rx = self._rx.split(b"\n", 1)
            if line.strip() == b"i" and self.dialect == "v1":
                self._send_info()

    def on_tick(self, now_ns: int) -> None:
        if self._t0_ns is None:
            server = self.server
            if self.boot_on_connect and server is not None and not server.connected:
                # Powered up with the port: a banner printed to no one would
                # be lost, as the first frames of a board booted unwatched.
                return
            self._t0_ns = now_ns
            for line in self.banner:
                self.send(line.encode("ascii") + b"\r\n")
            if self.dialect == "v1":
                self._send_info()
        due = math.floor((now_ns - self._t0_ns) * 1e-9 * self.rate_hz) + 1
        n = len(self._seq)
        while self.sent < due:
            if not self.loop and self.sent >= n:
                return
            self._send_frame(self.sent)
            self.sent += 1

    # ------------------------------------------------------------ frames
    def _send_info(self) -> None:
        info: dict[str, Any] = {
            "fw": self.firmware,
            "n": self.n_sensors,
            "rate_hz": self.rate_hz,
            "hx711_gain": 128,
            "mode": "IMU",
            "emulated": True,
        }
        self.send(encode_v1_info(info))

    def frame_line(self, i: int) -> bytes:
        """The line of frame ``i`` (without faults or garbage)."""
        n = len(self._seq)
        k, j = divmod(i, n)
        t = int(self._t_us[j]) + k * self._period_us
        hx = None
        if self._hx_counts is not None:
            h = int(np.searchsorted(self._hx_t, self._t_us[j], side="right")) - 1
            if h >= 0:
                hx = (
                    int(self._hx_n[h]) + k * self._hx_span,
                    int(self._hx_counts[h]),
                    int(self._hx_t[h]) + k * self._period_us,
                )
        missing = self.missing
        over = None if self.overlay is None else self.overlay(i)
        if over is not None:
            q_over, counts = over
            if counts is not None and hx is not None:
                hx = (hx[0], round(float(counts)), hx[2])
            q_over = np.asarray(q_over, dtype=np.float64)
            q14 = np.clip(np.round(q_over * 16384.0), -32768, 32767).astype(np.int64)
            legacy = np.clip(np.round(q_over * 10000.0), -32768, 32767)
            legacy = legacy.astype(np.int64)[:, [1, 2, 3, 0]]
        else:
            q14, legacy = self._q14[j], None
        if self.dialect == "v1":
            q = q14
            if missing:
                q = q.copy()
                q[sorted(missing)] = 0
            seq = int(self._seq[j]) + k * self._seq_span
            return encode_v1_frame(
                seq=seq,
                time_us=t,
                q=q.ravel().tolist(),
                cal=self._cal_raw[j].tolist(),
                hx=hx,
            )
        if legacy is not None:
            q = legacy
        else:
            q = self._legacy_q[j].copy()
            q[~self._valid[j]] = LEGACY_MISSING
        if missing:
            q[sorted(missing)] = LEGACY_MISSING
        line = encode_legacy_frame(0 if hx is None else hx[1], q.tolist())
        if self.legacy_buffer is not None and len(line) > self.legacy_buffer:
            line = line[: self.legacy_buffer - 1] + b"\n"
        return line

    def _send_frame(self, i: int) -> None:
        if self.garbage_rate and self.faults.rng.random() < self.garbage_rate:
            self.inject_garbage()
        while self._garbage:
            self.send_raw(self._garbage.pop(0))
        self.send(self.frame_line(i))
        every = self.legacy_calibration_every
        if self.dialect == "legacy" and every > 0 and (i + 1) % every == 0:
            s = self._cal_next
            self._cal_next = (s + 1) % self.n_sensors
            j = i % len(self._seq)
            self.send(encode_legacy_calibration(s, self._cal_levels[j, s].tolist()))
