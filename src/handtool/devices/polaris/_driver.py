"""The NDI Polaris driver: a Combined API session over pyserial or TCP."""

from __future__ import annotations

import contextlib
import logging
import os
import select
import threading
import time
from collections import deque
from collections.abc import Mapping
from typing import Any, ClassVar

import serial

from ..._checks import check_number, check_option
from ...exceptions import DeviceError
from .._base import Device, DeviceInfo, Frame
from .._transport import PORT_CHECKLIST, open_transport, selectable_fd
from .._url import DeviceURL
from ._codec import (
    COMM_CODES,
    ReplyReader,
    check_options,
)
from ._errors import PolarisWarning
from ._frame import PolarisFrame, ToolPose, _parse_tools
from ._polling import Polling
from ._rom import load_rom
from ._session import TX_FIRMWARE, SetupSession

__all__ = ["TX_FIRMWARE", "Polaris", "PolarisFrame", "ToolPose"]

_log = logging.getLogger("handtool.devices")

#: The port's read timeout (s): the longest a read blocks without bytes.
_READ_SLICE = 0.005
_DEFAULTS: dict[str, Any] = {
    "tools": None,
    "baud": 115200,
    "poll": "auto",
    "reply_options": 0x0801,
    "reset": "auto",
    "crc": True,
    "priority": "D",
    "reset_frame_counter": False,
    "reply_timeout": 1.0,
    "init_timeout": 1.0,
    "reset_timeout": 5.0,
    "comm_delay": 0.1,
    "init_delay": 0.1,
    "break_duration": 0.25,
    "frame_rate": 60.0,
    "max_timeouts": 3,
    "setup_tries": 3,
    "max_in_flight": 1,
}


class Polaris(SetupSession, Polling, Device):
    """NDI Polaris (Spectra, Vicra) or Vega, through the Combined API.

    ``open()`` runs the whole session: serial break and RESET when needed,
    INIT, VER, COMM to the working baud rate, free stale port handles
    (PHSR/PHF), for each tool PHRQ and PVWR upload of its .rom file, PINIT,
    PENA, then TSTART. Frames are polled with BX (binary), or TX (text) for
    firmware that misreports BX or on request. Every reply's CRC-16 is
    checked; ``ERRORxx`` replies raise :class:`~handtool.exceptions.ProtocolError`
    with ``.code`` and the code's meaning, ``WARNINGxx`` replies emit a
    :class:`PolarisWarning`. A tool not seen has NaN poses and its port
    status. The camera's frame number orders frames and removes repeats
    (polling faster than 60 Hz returns the same frame again).

    Parameters
    ----------
    url : str or DeviceURL
        ``polaris:///dev/ttyUSB0``, ``polaris+tcp://host:8765`` (Vega: no
        break, no baud switch) or ``polaris+pyserial://<pyserial URL>``.
        Query options such as ``?baud=115200&poll=tx`` become options.
    tools : mapping of str to path or bytes
        Tool name -> its .rom tool definition file (or the file's bytes),
        e.g. ``{"wrist": "wrist.rom", "tool": "tool.rom"}``. In a URL:
        ``tools=wrist=wrist.rom,tool=tool.rom``; ``tools=emulated`` (in a
        URL or here) gives
        :func:`~handtool.devices.polaris.emulated_tools`, the emulated rig's.
    baud : int, default=115200
        Working baud rate after COMM (serial only): 9600, 14400, 19200,
        38400, 57600, 115200, 230400, 921600 or 1228739.
    poll : {"auto", "bx", "tx"}, default="auto"
        ``"auto"``: BX unless the firmware is in :data:`TX_FIRMWARE`.
    reply_options : int or str, default=0x0801
        TX/BX reply options: 0x0001 transforms, 0x0800 also out-of-volume
        transforms, 0x1000 passive strays (BX only). A string is read as
        hexadecimal, as on the wire, and so is the URL option:
        ``?reply_options=0801`` (or ``0x0801``) is 0x0801.
    reset : {"auto", True, False}, default="auto"
        Serial break before INIT: ``True`` always, ``"auto"`` only when INIT
        fails (a device left at another baud rate), ``False`` never.
    crc : bool, default=True
        Send ``CMD:params<CRC>`` (True) or ``CMD params`` without CRC.
    priority : {"D", "S", "B"}, default="D"
        PENA tracking priority: dynamic, static, button box.
    reset_frame_counter : bool, default=False
        ``TSTART:80``: restart the camera's frame counter at 0.
    reply_timeout : float, default=1.0
        Seconds to wait for a setup command's reply; while tracking, the
        longest a poll waits (it is usually polled again much sooner, see
        the user guide) and, with ``max_timeouts``, how long without any
        reply before the device counts as lost.
    init_timeout : float, default=1.0
        Seconds to wait for the first INIT reply (before a break).
    reset_timeout : float, default=5.0
        Seconds to wait for ``RESET`` after a break.
    comm_delay, init_delay : float, default=0.1
        Pauses after COMM (before switching the host's baud) and after INIT.
    break_duration : float, default=0.25
        Seconds of the serial break that resets the device (>= 0).
    frame_rate : float, default=60.0
        The camera's rate, to pace polling.
    max_timeouts : int, default=3
        Polls in a row without a reply, and at least ``reply_timeout``
        seconds without any, before the device counts as lost (at least 1).
    setup_tries : int, default=3
        Tries of each setup command (INIT ... TSTART) before ``open()`` or
        ``reconnect()`` gives up: a reply that is lost, cut short, has a
        bad CRC or is an ``ERRORxx`` is retried after a short back-off
        (50, 100, 200 ms...) once the reply stream is re-synchronised. The
        final error says what each try got.
    max_in_flight : int, default=1
        Polls sent before their replies arrive. The Combined API is one
        reply per command; whether a device queues a second command while
        it answers the first is not documented, so the default waits for
        each reply, which bounds the frame rate at about one frame per
        round trip (20 frames/s at 50 ms of link latency). Over a link with
        latency to a device that queues commands (the emulator does), 8
        keeps a 60 Hz camera at its rate. Replies are in the order of the
        polls; each carries its frame number, so a lost one costs no frame.

    Notes
    -----
    Read from one thread. :meth:`close` may be called from another one:
    it waits for a read in progress (at most a few tens of milliseconds),
    a read after it returns ``None`` and iterating over the device ends.

    Examples
    --------
    >>> from handtool.devices.polaris import PolarisEmulator, synthetic_rom
    >>> emu = PolarisEmulator()
    >>> with emu.serve_pyserial() as address:
    ...     tools = {"wrist": synthetic_rom("wrist"), "tool": synthetic_rom("tool")}
    ...     with Polaris(f"polaris+pyserial://{address}", tools=tools, init_delay=0) as dev:
    ...         frame = dev.read()
    ...         dev.info().config["poll"], sorted(frame.tools), frame["tool"].visible
    ('bx', ['tool', 'wrist'], True)
    """

    plugin: ClassVar[str] = "polaris"
    emulator: ClassVar[str] = "handtool.devices.polaris:PolarisEmulator"

    def __init__(
        self,
        url: str | DeviceURL,
        *,
        tools: Mapping[str, str | os.PathLike[str] | bytes] | None = None,
        baud: int | None = None,
        poll: str | None = None,
        reply_options: int | None = None,
        reset: bool | str | None = None,
        crc: bool | None = None,
        priority: str | None = None,
        reset_frame_counter: bool | None = None,
        reply_timeout: float | None = None,
        init_timeout: float | None = None,
        reset_timeout: float | None = None,
        comm_delay: float | None = None,
        init_delay: float | None = None,
        break_duration: float | None = None,
        frame_rate: float | None = None,
        max_timeouts: int | None = None,
        setup_tries: int | None = None,
        max_in_flight: int | None = None,
    ) -> None:
        given = {k: v for k, v in locals().items() if k in _DEFAULTS and v is not None}
        super().__init__(url, **given)
        unknown = sorted(set(self.options) - set(_DEFAULTS))
        if unknown:
            raise ValueError(
                f"unknown Polaris option(s) {unknown!r} in {self.url.raw!r}; known options: "
                f"{sorted(_DEFAULTS)!r}."
            )
        opts = {**_DEFAULTS, **self.options}
        if opts["tools"] is None:
            raise ValueError(
                "Polaris needs tools: a mapping of tool names to .rom files, e.g. "
                "Polaris(url, tools={'wrist': 'wrist.rom', 'tool': 'tool.rom'})."
            )
        self.tools = _parse_tools(opts["tools"])
        self.baud = check_option("baud", opts["baud"], sorted(COMM_CODES))
        self.poll = str(opts["poll"]).lower()
        check_option("poll", self.poll, ["auto", "bx", "tx"])
        options = opts["reply_options"]
        if "reply_options" not in given and "reply_options" in self.url.query:
            options = self.url.query["reply_options"]  # the text, not 801
        if isinstance(options, str):  # hexadecimal, as on the wire: "0801"
            try:
                options = int(options, 16)
            except ValueError:
                raise ValueError(
                    f"reply_options={opts['reply_options']!r} is not a hexadecimal "
                    "option word; give four hex digits as on the wire, e.g. "
                    "reply_options=0801 in a URL or reply_options=0x0801."
                ) from None
        self.reply_options = check_options(options, binary=self.poll != "tx")
        self.reset = check_option("reset", opts["reset"], ["auto", True, False])
        self.crc = bool(opts["crc"])
        self.priority = check_option(
            "priority",
            opts["priority"],
            ["D", "S", "B"],
            why="D: dynamic, S: static, B: button box",
        )
        self.reset_frame_counter = bool(opts["reset_frame_counter"])
        for key in (
            "reply_timeout",
            "init_timeout",
            "reset_timeout",
            "comm_delay",
            "init_delay",
            "break_duration",
        ):
            seconds = check_number(
                key, opts[key], inclusive=True, what="a number of seconds"
            )
            setattr(self, key, seconds)
        self.frame_rate = check_number(
            "frame_rate", opts["frame_rate"], what="a number of frames a second"
        )
        self.max_timeouts = check_number(
            "max_timeouts",
            opts["max_timeouts"],
            low=1,
            inclusive=True,
            integer=True,
            what="a whole number of polls",
            why="the number of polls in a row without a reply before the device "
            "counts as lost",
        )
        for key in ("setup_tries", "max_in_flight"):
            count = check_number(
                key, opts[key], low=1, high=64, inclusive=True, integer=True
            )
            setattr(self, key, count)
        #: Polls answered with the frame already delivered: the driver polled
        #: before the camera's next frame (it polls a little faster than the
        #: camera so that no frame is missed). Not a fault.
        self.early_polls = 0
        #: Replies that came after their poll had timed out (still used).
        self.late_replies = 0
        self._roms = {
            name: load_rom(src, tool=name) for name, src in self.tools.items()
        }
        target = self.url.target.lower()
        self.serial_line = self.url.transport == "serial" or (
            self.url.transport == "pyserial" and not target.startswith("socket://")
        )
        self._port: serial.SerialBase | None = None
        self._fd: int | None = None  # the port's, where select() works on it
        self._left_at = (
            9600  # the baud rate a session of this driver left the device at
        )
        self._reader = ReplyReader(on_corrupt=self._record_corrupt)
        self.handles: dict[str, int] = {}
        self.version_text = ""
        self.firmware = ""
        self.mode = ""
        self.warnings: list[PolarisWarning] = []
        # Held while reading and while closing, so close() from another
        # thread never pulls the port from under a read.
        self._io_lock = threading.RLock()
        self._reset_session()

    def _reset_session(self) -> None:
        self._tracking = False
        self._lost: DeviceError | None = None
        self._in_flight: deque[float] = deque()  # send times of unanswered polls
        self._ready: deque[PolarisFrame] = deque()
        self._next_poll = 0.0
        self._last_frame: int | None = None
        self._timeouts = 0
        self._rx_at = 0.0
        self._reply_at = time.monotonic()  # the last reply to a poll
        self._srtt: float | None = None  # smoothed round trip of a poll
        self._rttvar = 0.0
        self._command_rtt: float | None = None  # of the last setup command
        self._rtts: deque[float] = deque(maxlen=100)  # recent round trips
        self._rtt_floor = 0.0
        # Expiry times of timed-out polls whose replies may still come late.
        self._presumed: deque[float] = deque()

    # ---------------------------------------------------------------- info
    def info(self) -> DeviceInfo:
        """What the device said about itself, and how it is connected."""
        return DeviceInfo(
            plugin=self.plugin,
            url=self.url.raw,
            firmware=self.firmware,
            config={
                "transport": self.url.transport,
                "baud": self.baud if self.serial_line else None,
                "poll": self.mode,
                "reply_options": self.reply_options,
                "frame_rate": self.frame_rate,
                "tools": {
                    name: {
                        "handle": self.handles.get(name),
                        "rom": src if isinstance(src, str | os.PathLike) else "<bytes>",
                        "rom_bytes": len(self._roms[name]),
                    }
                    for name, src in self.tools.items()
                },
                "version": self.version_text,
                "warnings": [str(w) for w in self.warnings],
            },
        )

    # ------------------------------------------------------------- session
    def _connect(self) -> None:
        self._reset_session()
        self._reader = ReplyReader(on_corrupt=self._record_corrupt)
        self._port = open_transport(self.url, baudrate=9600, timeout=_READ_SLICE)
        self._fd = selectable_fd(self._port)
        try:
            self._start_session()
        except BaseException:
            self._close_port()
            raise

    def _disconnect(self) -> None:
        with self._io_lock:
            if self._port is None:
                return
            try:
                if self._tracking and self._lost is None:
                    # Polls in flight: take their answers first, so that they
                    # are neither logged as stale nor taken for TSTOP's.
                    deadline = time.monotonic() + min(self.reply_timeout, 0.25)
                    while self._in_flight and time.monotonic() < deadline:
                        if self._wait_reply(deadline, self._poll_text) is not None:
                            self._in_flight.popleft()
                    self._in_flight.clear()
                    self._command(
                        "TSTOP", timeout=min(self.reply_timeout, 0.5), tries=1
                    )
            except (DeviceError, OSError):
                pass
            finally:
                self._tracking = False
                self._close_port()

    def _close_port(self) -> None:
        port, self._port, self._fd = self._port, None, None
        if port is not None:
            with contextlib.suppress(serial.SerialException, OSError):
                port.close()

    # ------------------------------------------------------------------ io
    def _lose(self, err: BaseException) -> DeviceError:
        """Mark the connection lost (once); the error to raise now."""
        self._note_down()
        if self._lost is None:
            self._lost = DeviceError(
                f"lost the connection to the Polaris at {self.url.target!r} ({err}). Frames "
                "read so far are kept; call reconnect() once it is back.\n"
                + PORT_CHECKLIST
            )
            return self._lost
        return self._still_lost()

    def _still_lost(self) -> DeviceError:
        """A fresh error for a connection lost earlier, chained to the first.

        (Raising the stored exception again would grow its traceback with
        every call.)
        """
        lost = self._lost
        assert lost is not None
        err = DeviceError(str(lost))
        err.__cause__ = lost
        return err

    def _write(self, data: bytes) -> None:
        port = self._port
        assert port is not None
        try:
            port.write(data)
        except (serial.SerialException, OSError) as err:
            raise self._lose(err) from err

    def _read_some(self, wait: float) -> bytes:
        """What has arrived, waiting up to ``wait`` s (not longer) for a first byte.

        Not longer: polls are paced by these waits, and one that ends a read
        slice late sends the next poll late, so that it no longer locks on
        just after the camera's frames (their receipt times then spread over a
        whole frame period). Where the port has a descriptor, ``select``
        returns the moment bytes come, and no later than asked.
        """
        port = self._port
        assert port is not None
        try:
            n = port.in_waiting
            if n:
                return port.read(n)
            if wait <= 0:
                return b""
            if self._fd is not None:
                ready, _, _ = select.select([self._fd], [], [], wait)
                if not ready:
                    return b""
                # readable with nothing queued: the peer is gone, which
                # read() raises
                return port.read(port.in_waiting or 1)
            end = time.monotonic() + wait
            while True:
                left = end - time.monotonic()
                if left < _READ_SLICE:  # a read would block past the end
                    if left > 0:
                        time.sleep(left)
                    n = port.in_waiting
                    return port.read(n) if n else b""
                first = port.read(1)
                if first:
                    n = port.in_waiting
                    return first + port.read(n) if n else first
        except (serial.SerialException, OSError) as err:
            raise self._lose(err) from err

    # -------------------------------------------------------------- frames
    def _read_frame(self, timeout: float | None) -> Frame | None:
        with self._io_lock:
            return self._poll_frame(timeout)

    @property
    def last_frame_number(self) -> int | None:
        """The NDI frame number of the last frame returned this session."""
        return self._last_frame
