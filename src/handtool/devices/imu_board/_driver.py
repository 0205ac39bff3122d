"""The glove board driver: a :class:`~handtool.devices.Device` over pyserial."""

from __future__ import annotations

import contextlib
import select
import threading
import time
from collections import deque
from typing import Any, ClassVar, Self

import serial

from ..._checks import check_number, check_option
from ...exceptions import DeviceError
from .._base import Device, DeviceInfo
from .._transport import open_transport, selectable_fd
from .._url import DeviceURL
from ._codec import PROTOCOL_VERSION
from ._frame import BoardFrame
from ._parser import DIALECTS, BoardParser

__all__ = ["INFO_REQUEST", "IMUBoard"]

#: What the driver sends to ask a v1 board for its info line.
INFO_REQUEST = b"i\n"

_DEFAULTS: dict[str, Any] = {
    "baud": 230400,
    "dialect": "auto",
    "n_sensors": 12,
    "max_line": 2048,
    "norm_tolerance": 0.1,
    "request_info": True,
    "salvage_truncated": False,
    "read_timeout": 0.05,
}


class IMUBoard(Device):
    """Driver of the glove board: 12 BNO055 IMUs and an HX711, over serial.

    Reads both wire dialects, recognised line by line: handtool's versioned
    protocol v1 and the original firmware's legacy lines (see the user guide
    page "Glove board protocol"). Frames are :class:`BoardFrame` objects
    with (w, x, y, z) unit quaternions, sensor to world.

    Nothing is dropped silently: every line that does not decode is counted
    in ``stats.corrupt`` and kept with its bytes in ``corrupt_log``; gaps in
    the v1 sequence number count as ``stats.dropped``; repeated frames as
    ``stats.duplicates``. When the connection is lost, the frames already
    received are still delivered, then :meth:`read` raises
    :class:`~handtool.exceptions.DeviceError` until :meth:`reconnect`.
    Frames received but not read when the board is closed are counted in
    ``stats.dropped``; a board opened again starts from fresh frames.

    Read from one thread. :meth:`close` may be called from another one: it
    waits for a read in progress (at most about 0.1 s), a read after it
    returns ``None`` and iterating over the board ends.

    Parameters
    ----------
    url : str or DeviceURL
        ``imu-board:///dev/ttyACM0?baud=230400``, ``imu-board+tcp://host:port``
        or ``imu-board+pyserial://<pyserial url>`` (``loop://`` or an
        emulator's in-process URL). Query options become keyword options.
    baud : int, default=230400
        Serial speed (USB CDC ignores it; a real UART needs 921600 for v1 at
        100 Hz).
    dialect : {"auto", "v1", "legacy"}, default="auto"
        Accept both dialects, or only one (lines of the other are corrupt).
    n_sensors : int, default=12
        IMUs per frame.
    max_line : int, default=2048
        Longest accepted line in bytes.
    norm_tolerance : float, default=0.1
        Raw quaternions whose norm is further than this from 1 are invalid.
    request_info : bool, default=True
        Send ``i`` on connect so a v1 board answers with its info line
        (legacy firmware ignores it).
    salvage_truncated : bool, default=False
        Deliver the complete sensors of legacy lines cut by the original
        firmware's 300-byte buffer (see :class:`BoardParser`).
    read_timeout : float, default=0.05
        Polling period in seconds of transports without a file descriptor
        (in-process pyserial URLs).

    Examples
    --------
    The emulated board (:class:`BoardEmulator`), served in process, playing
    the original firmware's lines:

    >>> from handtool.devices.imu_board import BoardEmulator
    >>> emu = BoardEmulator(dialect="legacy")
    >>> with emu.serve_pyserial() as address:
    ...     with IMUBoard(f"imu-board+pyserial://{address}") as board:
    ...         frame = board.read(timeout=1.0)
    >>> frame.dialect, frame.quaternions.shape, bool(frame.valid.all())
    ('legacy', (12, 4), True)
    >>> board.info().firmware
    'legacy firmware (reports no version)'
    """

    plugin: ClassVar[str] = "imu-board"
    emulator: ClassVar[str] = "handtool.devices.imu_board:BoardEmulator"

    def __init__(
        self,
        url: str | DeviceURL,
        *,
        baud: int | None = None,
        dialect: str | None = None,
        n_sensors: int | None = None,
        max_line: int | None = None,
        norm_tolerance: float | None = None,
        request_info: bool | None = None,
        salvage_truncated: bool | None = None,
        read_timeout: float | None = None,
    ) -> None:
        # None: the URL's query option, else the default.
        given = {k: v for k, v in locals().items() if k in _DEFAULTS and v is not None}
        super().__init__(url, **given)
        unknown = sorted(set(self.options) - set(_DEFAULTS))
        if unknown:
            raise ValueError(
                f"unknown imu-board option(s) {unknown!r} in {self.url.raw!r}; known "
                f"options: {sorted(_DEFAULTS)!r}."
            )
        opts = {**_DEFAULTS, **self.options}
        for key in ("baud", "n_sensors", "max_line"):
            opts[key] = check_number(f"imu-board option {key}", opts[key], integer=True)
        check_option("imu-board option dialect", opts["dialect"], DIALECTS)
        for key in ("request_info", "salvage_truncated"):
            check_option(f"imu-board option {key}", opts[key], [True, False])
        for key in ("norm_tolerance", "read_timeout"):
            opts[key] = check_number(f"imu-board option {key}", opts[key])
        self.baud: int = opts["baud"]
        self.dialect: str = opts["dialect"]
        self.n_sensors: int = opts["n_sensors"]
        self.max_line: int = opts["max_line"]
        self.norm_tolerance: float = float(opts["norm_tolerance"])
        self.request_info: bool = opts["request_info"]
        self.read_timeout: float = float(opts["read_timeout"])
        self.parser = BoardParser(
            n_sensors=self.n_sensors,
            dialect=self.dialect,
            max_line=self.max_line,
            norm_tolerance=self.norm_tolerance,
            salvage_truncated=opts["salvage_truncated"],
            on_corrupt=self._record_corrupt,
        )
        self._port: serial.SerialBase | None = None
        self._fd: int | None = None
        self._queue: deque[BoardFrame] = deque()
        self._lost: BaseException | None = None
        self._discarded = 0  # frames parsed but never read before close()
        # Held while reading and while closing, so close() from another
        # thread never pulls the port (or the parser) from under a read.
        self._io_lock = threading.RLock()

    # ------------------------------------------------------------- counters
    @property
    def dialect_seen(self) -> str | None:
        """The dialect of the last line decoded (``None`` before the first)."""
        return self.parser.dialect_seen

    @property
    def hx711_dropped(self) -> int:
        """HX711 samples the board converted but never sent (v1 counter gaps)."""
        return self.parser.hx711_dropped

    @property
    def restarts(self) -> int:
        """Times the board's sequence or clock went backwards (it rebooted)."""
        return self.parser.restarts

    @property
    def connection_lost(self) -> BaseException | None:
        """The error that ended the connection, until :meth:`reconnect`."""
        return self._lost

    def info(self) -> DeviceInfo:
        """Firmware and configuration; complete once the first lines arrived.

        A v1 board reports itself in its info line (asked for on connect);
        legacy firmware reports nothing, so ``firmware`` says so.
        """
        board = dict(self.parser.info)
        seen = self.parser.dialect_seen
        if "fw" in board:
            firmware = str(board["fw"])
        elif seen == "legacy":
            firmware = "legacy firmware (reports no version)"
        else:
            firmware = ""
        return DeviceInfo(
            plugin=self.plugin,
            url=self.url.raw,
            firmware=firmware,
            config={
                "dialect": seen or "unknown",
                "dialect_option": self.dialect,
                "protocol_version": PROTOCOL_VERSION if seen == "v1" else None,
                "baud": self.baud,
                "n_sensors": self.n_sensors,
                "transport": self.url.transport,
                "board": board,
            },
        )

    # ---------------------------------------------------------- connection
    def open(self) -> Self:
        """Connect; frames left from an earlier session are not delivered."""
        if not self._is_open:
            with self._io_lock:
                self._discard_queue()
        return super().open()

    def close(self) -> None:
        """Close the port; frames received but not read count as dropped."""
        super().close()
        with self._io_lock:
            self._discard_queue()

    def _discard_queue(self) -> None:
        if self._queue:
            self._discarded += len(self._queue)
            self._queue.clear()
            self._sync_stats()

    def _connect(self) -> None:
        port = open_transport(
            self.url, baudrate=self.baud, timeout=0, write_timeout=1.0
        )
        fd = selectable_fd(port)
        if fd is None:
            port.timeout = self.read_timeout
        self._port, self._fd, self._lost = port, fd, None
        if self.request_info:
            try:
                port.write(INFO_REQUEST)
            except (serial.SerialException, OSError) as err:
                self._close_port()
                raise DeviceError(
                    f"imu-board {self.url.target!r} opened but cannot be written to "
                    f"({err}); is another program holding it?"
                ) from err

    def _disconnect(self) -> None:
        with self._io_lock:
            if self._port is not None:
                self._queue.extend(self.parser.flush(reason="port closed mid-line"))
                self._sync_stats()
            self._close_port()

    def _close_port(self) -> None:
        port, self._port, self._fd = self._port, None, None
        if port is not None:
            with contextlib.suppress(serial.SerialException, OSError):
                port.close()

    def _lose(self, err: BaseException) -> None:
        self._note_down()
        self._queue.extend(self.parser.flush(reason="connection lost mid-line"))
        self._lost = err
        self._close_port()
        self._sync_stats()

    def _sync_stats(self) -> None:
        parser = self.parser
        self.stats.dropped = parser.dropped + self._discarded
        self.stats.duplicates = parser.duplicates
        self.stats.text = parser.text
        self.stats.partial = parser.partial

    @property
    def bad_entries(self) -> dict[int, int]:
        """Per sensor, frames whose entry for it was absent or malformed.

        The sensor is invalid in them, the rest of the frame delivered; only
        sensors with a count are listed.
        """
        return {int(i): int(c) for i, c in enumerate(self.parser.bad_entries) if c}

    @property
    def text_lines(self) -> list[bytes]:
        """The last 100 text lines the board printed (boot banners...)."""
        return list(self.parser.text_log)

    # -------------------------------------------------------------- frames
    def _deliver(self) -> BoardFrame:
        self.stats.received += 1
        return self._queue.popleft()

    def _read_frame(self, timeout: float | None) -> BoardFrame | None:
        with self._io_lock:
            return self._next_frame(timeout)

    def _next_frame(self, timeout: float | None) -> BoardFrame | None:
        if self._queue:
            return self._deliver()
        if not self._is_open:  # closed, from another thread
            return None
        if self._lost is not None or self._port is None:
            raise DeviceError(
                f"imu-board {self.url.target!r} is disconnected ({self._lost}); "
                f"{self.stats.received} frames were received before. Plug it back "
                "in and call reconnect()."
            )
        deadline = None if timeout is None else time.monotonic() + timeout
        port = self._port
        while True:
            if not self._is_open:  # close() is waiting for this read
                return None
            wait = (
                self.read_timeout if deadline is None else deadline - time.monotonic()
            )
            try:
                data = self._read_bytes(port, max(wait, 0.0))
            except (serial.SerialException, OSError) as err:
                self._lose(err)
                if self._queue:
                    return self._deliver()
                raise DeviceError(
                    f"imu-board {self.url.target!r} stopped answering ({err}); "
                    f"{self.stats.received} frames were received before. Check the "
                    "cable, then call reconnect()."
                ) from err
            if data:
                self._queue.extend(self.parser.feed(data, time.monotonic_ns()))
                self._sync_stats()
                if self._queue:
                    return self._deliver()
            if deadline is not None and time.monotonic() >= deadline:
                return None

    def _read_bytes(self, port: serial.SerialBase, wait: float) -> bytes:
        """Everything available, waiting up to ``wait`` seconds for a first byte."""
        if self._fd is not None:
            if wait > 0:
                # In slices, so that a close() from another thread waits
                # at most one of them.
                ready, _, _ = select.select([self._fd], [], [], min(wait, 0.1))
                if not ready:
                    return b""
            return port.read(65536)
        n = port.in_waiting
        if n:
            return port.read(n)
        if wait <= 0:
            return b""
        wait = min(wait, self.read_timeout)
        if port.timeout != wait:
            port.timeout = wait
        first = port.read(1)
        if not first:
            if not port.is_open:
                raise serial.SerialException("port closed")
            return b""
        n = port.in_waiting
        return first + port.read(n) if n else first
