"""The NDI Polaris driver: a Combined API session over pyserial or TCP."""

from __future__ import annotations

import contextlib
import logging
import math
import numbers
import os
import re
import threading
import time
import warnings
from collections import deque
from collections.abc import Callable, Mapping
from typing import Any, ClassVar

import serial

from ...exceptions import DeviceError, ProtocolError
from .._base import Device, DeviceInfo, Frame
from .._transport import PORT_CHECKLIST, open_transport
from .._url import DeviceURL
from ._codec import (
    COMM_CODES,
    Reply,
    ReplyReader,
    check_options,
    encode_command,
    freeze_tag,
    hex_chunks,
    parse_bx,
    parse_phsr,
    parse_tx,
)
from ._errors import ERROR_CODES, PolarisWarning, error_from_reply, warning_from_reply
from ._frame import PolarisFrame, ToolPose, _parse_tools
from ._rom import load_rom

__all__ = ["TX_FIRMWARE", "Polaris", "PolarisFrame", "ToolPose"]

_log = logging.getLogger("handtool.devices")

#: Firmware (``Freeze Tag``) known to misreport BX with three or more tools;
#: polled with TX whatever the tool count, to be safe.
TX_FIRMWARE = frozenset(
    {
        "polaris spectra rev 006",
        "polaris spectra rev 007",
        "polaris vega 008",
        "aurora rev 007",
        "aurora rev 008",
    }
)
#: A reply that pauses this long (s) mid-way is taken as ended.
_IDLE_GAP = 0.05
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
#: Setup commands whose retry may find the first try done (its reply was
#: lost): these ERROR codes then mean success.
_DONE_ON_RETRY = {"PHF": {"08"}, "TSTART": {"0C"}, "TSTOP": {"0C"}}
_ERROR_OR_WARNING = re.compile(rb"(?:ERROR|WARNING)[0-9A-Fa-f]{2}")
_OKAY = re.compile(rb"OKAY|(?:ERROR|WARNING)[0-9A-Fa-f]{2}")
_HANDLE = re.compile(rb"[0-9A-Fa-f]{2}|(?:ERROR|WARNING)[0-9A-Fa-f]{2}")
_okay_shape = _OKAY.fullmatch
_handle_shape = _HANDLE.fullmatch


class Polaris(Device):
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
        ``tools=wrist=wrist.rom,tool=tool.rom``.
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
        Seconds to wait for a reply.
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
        self.baud = opts["baud"]
        if self.baud not in COMM_CODES:
            raise ValueError(
                f"baud must be one of {sorted(COMM_CODES)!r}, got {self.baud!r}."
            )
        self.poll = str(opts["poll"]).lower()
        if self.poll not in ("auto", "bx", "tx"):
            raise ValueError(
                f"poll must be 'auto', 'bx' or 'tx', got {opts['poll']!r}."
            )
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
        self.reset = opts["reset"]
        if self.reset not in ("auto", True, False):
            raise ValueError(
                f"reset must be 'auto', True or False, got {self.reset!r}."
            )
        self.crc = bool(opts["crc"])
        self.priority = opts["priority"]
        if self.priority not in ("D", "S", "B"):
            raise ValueError(
                f"priority must be 'D', 'S' or 'B', got {self.priority!r}."
            )
        self.reset_frame_counter = bool(opts["reset_frame_counter"])
        for key in (
            "reply_timeout",
            "init_timeout",
            "reset_timeout",
            "comm_delay",
            "init_delay",
        ):
            value = opts[key]
            if (
                not isinstance(value, int | float)
                or isinstance(value, bool)
                or not value >= 0
            ):
                raise ValueError(
                    f"{key} must be a number of seconds >= 0, got {value!r}."
                )
            setattr(self, key, float(value))
        self.break_duration = _number(opts["break_duration"], "break_duration", 0.0)
        self.frame_rate = _number(opts["frame_rate"], "frame_rate", 0.0, strict=True)
        max_timeouts = opts["max_timeouts"]
        if not isinstance(max_timeouts, numbers.Integral) or isinstance(
            max_timeouts, bool
        ):
            raise ValueError(
                f"max_timeouts must be a whole number of polls >= 1, got "
                f"{max_timeouts!r}."
            )
        if max_timeouts < 1:
            raise ValueError(
                f"max_timeouts={max_timeouts!r} must be at least 1 (the number of "
                "polls in a row without a reply before the device counts as lost)."
            )
        self.max_timeouts = int(max_timeouts)
        for key in ("setup_tries", "max_in_flight"):
            value = opts[key]
            if (
                not isinstance(value, numbers.Integral)
                or isinstance(value, bool)
                or not 1 <= value <= 64
            ):
                raise ValueError(
                    f"{key} must be a whole number in [1, 64], got {value!r}."
                )
            setattr(self, key, int(value))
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
        try:
            self._start_session()
        except BaseException:
            self._close_port()
            raise

    def _start_session(self) -> None:
        if self.serial_line and self.reset is True:
            self._break_reset()
        try:
            self._init()
        except DeviceError as err:
            if not self.serial_line or self.reset is False or err_has_code(err):
                raise
            self._break_reset()
            self._command("INIT")
        time.sleep(self.init_delay)
        self.version_text = self._command("VER", "0").payload.decode("ascii", "replace")
        self.firmware = freeze_tag(self.version_text)
        if self.serial_line and self.baud != 9600:
            self._switch_baud()
        for handle, _ in parse_phsr(self._command("PHSR", "01").payload):
            self._command("PHF", f"{handle:02X}")
        self.handles = {}
        for name, rom in self._roms.items():
            reply = self._command("PHRQ", "*********1****").payload
            handle = int(reply[:2], 16)  # the shape was checked
            self.handles[name] = handle
            for address, data in hex_chunks(rom):
                self._command("PVWR", f"{handle:02X}{address:04X}{data}")
        for handle in self.handles.values():
            self._command("PINIT", f"{handle:02X}")
        for handle in self.handles.values():
            self._command("PENA", f"{handle:02X}{self.priority}")
        self._command("TSTART", "80" if self.reset_frame_counter else "")
        self._tracking = True
        if self._command_rtt is not None:  # a first guess of a poll's round trip
            self._srtt, self._rttvar = self._command_rtt, self._command_rtt / 2
        tx = self.poll == "tx" or (
            self.poll == "auto" and self.firmware.lower() in TX_FIRMWARE
        )
        self.mode = "tx" if tx else "bx"
        self.reply_options = check_options(self.reply_options, binary=not tx)
        self._poll_command = encode_command(
            self.mode.upper(), f"{self.reply_options:04X}", crc=self.crc
        )
        self._poll_text = f"{self.mode.upper()}:{self.reply_options:04X}"
        self._reader.expect = _tx_shape(self.reply_options) if tx else None

    def _init(self) -> None:
        """INIT, where the device may be: at 9600 baud (powered up, or after a
        break) or, on a serial line, at the working rate an earlier session
        left it at (a cable pulled and plugged back in)."""
        port = self._port
        assert port is not None
        rates = [9600]
        if self.serial_line and self.baud != 9600:
            rates.append(self.baud)
        failures: list[str] = []
        for attempt in range(self.setup_tries):
            if attempt:
                time.sleep(0.05 * 2 ** (attempt - 1))
            for rate in rates:
                if port.baudrate != rate:
                    port.baudrate = rate
                try:
                    self._command("INIT", timeout=self.init_timeout, tries=1)
                except _CommandFailedError as err:
                    failures.append(
                        f"try {attempt + 1} at {rate} baud: {err.outcomes[0]}"
                    )
                    continue
                return
        if port.baudrate != 9600:
            port.baudrate = 9600
        raise DeviceError(
            f"the Polaris at {self.url.target!r} did not answer 'INIT:' in "
            f"{self.setup_tries} tries at {' or '.join(map(str, rates))} baud "
            f"({'; '.join(failures)}). Is it powered and on this port?\n"
            + PORT_CHECKLIST
        )

    def _switch_baud(self) -> None:
        """COMM to the working rate; a lost OKAY may hide a switch that happened."""
        params = f"{COMM_CODES[self.baud]}0000"
        port = self._port
        assert port is not None
        failures: list[str] = []
        for attempt in range(self.setup_tries):
            # Where the device may be now: where INIT found it, else the other.
            first = port.baudrate
            for rate in (first, self.baud if first == 9600 else 9600):
                if port.baudrate != rate:
                    port.baudrate = rate
                try:
                    self._command("COMM", params, tries=1)
                except _CommandFailedError as err:
                    failures.append(
                        f"try {attempt + 1} at {rate} baud: {err.outcomes[0]}"
                    )
                    continue
                except ProtocolError as err:
                    failures.append(
                        f"try {attempt + 1} at {rate} baud: {_first_line(err)}"
                    )
                    continue
                if rate != self.baud:
                    time.sleep(self.comm_delay)
                    port.baudrate = self.baud
                return
            time.sleep(0.05 * 2**attempt)
        raise DeviceError(
            f"the Polaris at {self.url.target!r} did not take {'COMM:' + params!r} "
            f"in {self.setup_tries} tries ({'; '.join(failures)}).\n" + PORT_CHECKLIST
        )

    def _break_reset(self) -> None:
        port = self._port
        assert port is not None
        try:
            if port.baudrate != 9600:
                port.baudrate = 9600
            port.reset_input_buffer()
            port.send_break(self.break_duration)
        except (serial.SerialException, OSError) as err:
            raise self._lose(err) from err
        self._reader.finish()
        deadline = time.monotonic() + self.reset_timeout
        while True:
            reply = self._wait_reply(deadline, "break")
            if reply is None and time.monotonic() < deadline:
                continue  # bad bytes, not silence: keep waiting for RESET
            if reply is None:
                raise DeviceError(
                    f"no RESET from the Polaris at {self.url.target!r} within "
                    f"{self.reset_timeout} s of a serial break. A pty or TCP link cannot "
                    "carry a break; pass reset=False there.\n" + PORT_CHECKLIST
                )
            if reply.payload == b"RESET":
                return
            self._record_corrupt(reply.payload, "reply before RESET after a break")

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
        port, self._port = self._port, None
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
        try:
            self._port.write(data)
        except (serial.SerialException, OSError) as err:
            raise self._lose(err) from err

    def _read_some(self, wait: float) -> bytes:
        port = self._port
        try:
            n = port.in_waiting
            if n:
                return port.read(n)
            if wait <= 0:
                return b""
            if wait < _READ_SLICE:  # a read would block a whole slice
                time.sleep(wait)
                n = port.in_waiting
                return port.read(n) if n else b""
            end = time.monotonic() + wait
            while True:
                first = port.read(1)
                if first:
                    n = port.in_waiting
                    return first + port.read(n) if n else first
                if time.monotonic() >= end:
                    return b""
        except (serial.SerialException, OSError) as err:
            raise self._lose(err) from err

    def _drain_stale(self, before: str) -> None:
        """Log whatever arrived unasked (late replies of timed-out commands)."""
        stale = self._reader.feed(self._read_some(0.0)) + self._reader.finish()
        for reply in stale:
            self._record_corrupt(
                reply.payload,
                f"stale reply before {before!r} (its command had timed out)",
            )

    def _wait_reply(self, deadline: float, command: str) -> Reply | None:
        """The next reply before ``deadline``; ``None`` on silence or when
        bad bytes came instead (``self._reader.last_fault`` says which)."""
        corrupt = self._reader.corrupt
        quiet_since = time.monotonic()
        while True:
            data = self._read_some(0.0)
            if not data:
                left = deadline - time.monotonic()
                if left <= 0:
                    replies = self._reader.finish()
                    if not replies:
                        return None
                else:
                    data = self._read_some(min(left, 0.02))
            if data:
                quiet_since = time.monotonic()
                replies = self._reader.feed(data)
            elif (
                self._reader.pending and time.monotonic() - quiet_since > 4 * _IDLE_GAP
            ):
                replies = self._reader.finish()  # cut short: the rest is not coming
            else:
                replies = []
            if replies:
                for extra in replies[1:]:
                    self._record_corrupt(
                        extra.payload, f"unexpected extra reply to {command!r}"
                    )
                return replies[0]
            if self._reader.corrupt > corrupt and not self._reader.pending:
                return None  # answered with bad bytes: no need to wait longer

    def _command(
        self,
        name: str,
        params: str = "",
        *,
        timeout: float | None = None,
        tries: int | None = None,
    ) -> Reply:
        """Send one command and return its (non-error) reply, retrying.

        Each try that gets silence, bad bytes, an ``ERRORxx`` or a reply of
        the wrong shape is retried (``setup_tries`` in all) after a back-off
        in which the reply stream is re-synchronised; the final error says
        what each try got.
        """
        if self._lost is not None:
            raise self._still_lost()
        text = f"{name}:{params}"
        wait = self.reply_timeout if timeout is None else timeout
        tries = self.setup_tries if tries is None else tries
        shape = _shape_of(name)
        reader = self._reader
        outcomes: list[str] = []
        last_error: ProtocolError | None = None
        for attempt in range(tries):
            if attempt:
                # Re-synchronise: let a late or partial reply arrive, then
                # settle and log it, so the next reply is this try's.
                time.sleep(0.05 * 2 ** (attempt - 1))
                reader.finish()
            reader.expect = shape
            self._drain_stale(text)
            faults_before = dict(reader.faults)
            self._write(encode_command(name, params, crc=self.crc))
            sent = time.monotonic()
            reply = self._wait_reply(sent + wait, text)
            self._command_rtt = time.monotonic() - sent
            if reply is None:
                kinds = [k for k, n in reader.faults.items() if n > faults_before[k]]
                outcomes.append(_describe_faults(kinds, wait))
                continue
            payload = reply.payload
            if not reply.binary:
                err = error_from_reply(payload, text)
                if err is not None:
                    if attempt and err.code in _DONE_ON_RETRY.get(name, ()):
                        return Reply(False, b"OKAY")  # the lost first try did it
                    last_error = err
                    outcomes.append(f"ERROR{err.code} ({_meaning(err)})")
                    continue
                warning = warning_from_reply(payload, text)
                if warning is not None:
                    if shape is not _okay_shape:
                        outcomes.append(f"WARNING{warning.code} instead of its data")
                        continue
                    self.warnings.append(warning)
                    warnings.warn(warning, stacklevel=3)
                    return reply
            if shape is not None and (reply.binary or not shape(payload)):
                outcomes.append(f"a reply of the wrong shape ({payload[:40]!r})")
                continue
            return reply
        reader.expect = None
        what = "; ".join(f"try {i + 1}: {o}" for i, o in enumerate(outcomes))
        if last_error is not None and len(outcomes) == 1:
            raise last_error
        if last_error is not None and all(o.startswith("ERROR") for o in outcomes):
            raise ProtocolError(
                f"{last_error} ({tries} tries: {what})",
                raw=last_error.raw,
                code=last_error.code,
            )
        silent = all(o.startswith("no reply") for o in outcomes)
        raise _CommandFailedError(
            outcomes,
            f"the Polaris at {self.url.target!r} did not answer {text!r} properly in "
            f"{tries} {'try' if tries == 1 else 'tries'} ({what})."
            + (
                " Is it powered and on this port, at the right baud rate?"
                if silent
                else ""
            )
            + "\n"
            + PORT_CHECKLIST,
        )

    # -------------------------------------------------------------- frames
    def _read_frame(self, timeout: float | None) -> Frame | None:
        with self._io_lock:
            return self._poll_frame(timeout)

    def _poll_timeout(self, period: float) -> float:
        """Seconds to wait for a poll's reply before polling again, at most
        ``reply_timeout``: half a camera period plus the link's round trip
        and its spread, so that the poll again still gets the frame whose
        reply was lost. (With polls pipelined, the shortest recent round
        trip and 1.5 periods: a lost reply leaves a poll on the books that
        inflates the measured round trips, which must not lengthen the
        timeout that clears it.)"""
        if self.max_in_flight > 1 and self._rtts:
            return min(1.5 * period + self._rtt_floor, self.reply_timeout)
        rtt = 0.0 if self._srtt is None else self._srtt + 4 * self._rttvar
        return min(0.5 * period + rtt, self.reply_timeout)

    def _poll_frame(self, timeout: float | None) -> Frame | None:
        if self._ready:
            return self._ready.popleft()
        if not self._is_open:  # closed, from another thread
            return None
        if self._lost is not None:
            raise self._still_lost()
        deadline = None if timeout is None else time.monotonic() + timeout
        period = 1.0 / self.frame_rate
        reader = self._reader
        in_flight = self._in_flight
        while True:
            if not self._is_open:  # close() is waiting for this read
                return None
            now = time.monotonic()
            if len(in_flight) < self.max_in_flight and now >= self._next_poll:
                self._write(self._poll_command)
                in_flight.append(now)
                if (
                    self.max_in_flight > 1
                ):  # a steady stream a little faster than the camera
                    self._next_poll = now + 0.8 * period
                continue
            # Wait for bytes until the next thing to do: a poll due, the
            # oldest poll timing out, or the caller's deadline.
            until = self._next_poll if len(in_flight) < self.max_in_flight else math.inf
            if in_flight:
                until = min(until, in_flight[0] + self._poll_timeout(period))
            if deadline is not None:
                until = min(until, deadline)
            wait = max(min(until - now, _IDLE_GAP), 0.0)
            corrupt_before = reader.corrupt
            data = self._read_some(wait)
            replies = reader.feed(data)
            if data:  # stamped after parsing: a slow parse is not a silent line
                self._rx_at = time.monotonic()
            elif reader.pending and time.monotonic() - self._rx_at > _IDLE_GAP:
                # A stall of this thread looks like a silent line too: take
                # what has arrived meanwhile before cutting the reply short.
                more = self._read_some(0.0)
                if more:
                    replies = reader.feed(more)
                    self._rx_at = time.monotonic()
                else:
                    replies = reader.finish()  # the rest is not coming
            now = time.monotonic()
            if reader.corrupt > corrupt_before and not reader.pending and in_flight:
                in_flight.popleft()  # answered with bad bytes: ask again now
                self._next_poll = min(self._next_poll, now)
            for reply in replies:
                self._take_reply(reply, now, period)
            if self._ready:
                return self._ready.popleft()
            # (A reply still arriving is not late: a poll now would only
            # have its answer interleaved with the rest of this one.)
            receiving = reader.pending and now - self._rx_at < _IDLE_GAP
            if (
                in_flight
                and not receiving
                and now - in_flight[0] >= self._poll_timeout(period)
            ):
                self._poll_timed_out(now)
                continue
            if deadline is not None and now >= deadline:
                return None

    def _take_reply(self, reply: Reply, now: float, period: float) -> None:
        """One reply to a poll: a frame (queued), a repeat, an error or junk."""
        presumed, in_flight = self._presumed, self._in_flight
        while presumed and presumed[0] < now:
            presumed.popleft()  # long enough: that reply was lost
        # Replies come in the order of the polls. With one poll at a time, a
        # reply much sooner after the poll in flight than a round trip
        # answers the poll that had timed out (late, not lost): taking it for
        # the new poll's would leave two in flight from then on. (With more
        # in flight, one lost reply leaves one poll too many on the books
        # until a timeout clears it: harmless.)
        srtt = self._srtt or 0.0
        late = (
            self.max_in_flight == 1
            and presumed
            and in_flight
            and now - in_flight[0] < 0.5 * srtt
        )
        if in_flight and not late:
            rtt = now - in_flight.popleft()
            self._rtts.append(rtt)
            self._rtt_floor = min(self._rtts)
            if self._srtt is None:
                self._srtt, self._rttvar = rtt, rtt / 2
            else:  # as TCP does (RFC 6298)
                self._rttvar += 0.25 * (abs(self._srtt - rtt) - self._rttvar)
                self._srtt += 0.125 * (rtt - self._srtt)
        else:
            if presumed:
                presumed.popleft()
            self.late_replies += 1
        self._reply_at = now
        self._timeouts = 0
        frame = self._frame_from(reply, period)
        if frame is not None:
            self._ready.append(frame)

    def _poll_timed_out(self, now: float) -> None:
        sent = self._in_flight.popleft()
        if self.max_in_flight == 1:  # its reply may yet come, about now
            self._presumed.append(now + self._poll_timeout(1.0 / self.frame_rate))
        self.stats.timeouts += 1  # not corrupt: nothing came
        _log.debug(
            "no reply to %r within %.3f s; polled again", self._poll_text, now - sent
        )
        self._next_poll = min(self._next_poll, now)
        self._timeouts += 1
        if (
            self._timeouts >= self.max_timeouts
            and now - self._reply_at >= self.reply_timeout
        ):
            for reply in self._reader.finish():
                self._record_corrupt(
                    reply.payload, f"late reply to {self._poll_text!r}"
                )
            raise self._lose(
                TimeoutError(
                    f"{self._timeouts} polls in a row without a reply, none for "
                    f"{now - self._reply_at:.1f} s"
                )
            )

    def _frame_from(self, reply: Reply, period: float) -> PolarisFrame | None:
        host_ns = time.monotonic_ns()
        payload = reply.payload
        if not reply.binary:
            err = error_from_reply(payload, self._poll_text)
            if err is not None:
                # The device is there and answered: poll again a frame later
                # (an ERROR repeated at once would only come back faster).
                self._next_poll = time.monotonic() + period
                self.stats.device_errors += 1
                raise err
            warning = warning_from_reply(payload, self._poll_text)
            if warning is not None:
                self._next_poll = time.monotonic() + period
                self.stats.device_errors += 1
                self.warnings.append(warning)
                warnings.warn(warning, stacklevel=4)
                return None
        if reply.binary != (self.mode == "bx"):
            self._record_corrupt(
                payload, f"reply of the wrong kind to {self._poll_text!r}"
            )
            return None
        try:
            parsed = (parse_bx if reply.binary else parse_tx)(
                payload, self.reply_options
            )
        except ProtocolError as err:
            self._record_corrupt(payload, str(err))
            return None
        counter = max((t.frame for t in parsed.tools), default=-1)
        if counter < 0:
            self._record_corrupt(
                payload, "tracking reply without a frame number (no tool enabled)"
            )
            self._next_poll = time.monotonic() + period
            return None
        last = self._last_frame
        if last is not None and counter <= last:
            if counter == last:  # polled before the camera's next frame
                self.early_polls += 1
                if self.max_in_flight == 1:
                    self._next_poll = time.monotonic() + period / 8
            else:  # the device sent an older frame again
                self.stats.duplicates += 1
            return None
        if last is not None and counter > last + 1:
            self.stats.dropped += counter - last - 1
        self._last_frame = counter
        if self.max_in_flight == 1:
            self._next_poll = time.monotonic() + 0.75 * period
        records = {t.handle: t for t in parsed.tools}
        tools = {
            name: ToolPose.from_record(records.get(h), h)
            for name, h in self.handles.items()
        }
        self.stats.received += 1
        return PolarisFrame(host_ns, counter, tools, parsed.system_status)

    @property
    def last_frame_number(self) -> int | None:
        """The NDI frame number of the last frame returned this session."""
        return self._last_frame


def _number(value: Any, name: str, low: float, *, strict: bool = False) -> float:
    """``value`` as a float ``>= low`` (``> low`` if strict), or a ValueError."""
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool)
    ok = ok and (value > low if strict else value >= low)
    if not ok:  # also False for NaN
        raise ValueError(
            f"{name} must be a number {'>' if strict else '>='} {low:g}, got {value!r}."
        )
    return float(value)


class _CommandFailedError(DeviceError):
    """A command that got no proper reply; ``outcomes`` says what each try got."""

    def __init__(self, outcomes: list[str], message: str) -> None:
        super().__init__(message)
        self.outcomes = outcomes


def err_has_code(err: BaseException) -> bool:
    """Whether an error is an NDI ``ERRORxx`` reply (the device answered)."""
    return isinstance(err, ProtocolError) and err.code is not None


def _first_line(err: BaseException) -> str:
    return str(err).split("\n", 1)[0]


def _meaning(err: ProtocolError) -> str:
    return ERROR_CODES.get(str(err.code), "a code handtool's table does not list")


def _describe_faults(kinds: list[str], wait: float) -> str:
    """What a try got instead of a reply, from the reader's fault kinds."""
    if not kinds:
        return f"no reply within {wait} s (silence)"
    names = {
        "bad_crc": "a reply with a bad CRC",
        "truncated": "a truncated reply",
        "junk": "junk bytes",
    }
    return " and ".join(names[k] for k in kinds)


def _shape_of(name: str) -> Callable[[bytes], bool] | None:
    """The payload shape of a setup command's reply (``ERRORxx`` included)."""
    if name in ("PHRQ",):
        return _handle_shape  # type: ignore[return-value]
    if name == "PHSR":
        return _phsr_shape
    if name in ("VER", "BEEP", "APIREV", "TX", "BX"):
        return None
    return _okay_shape  # type: ignore[return-value]


def _phsr_shape(payload: bytes) -> bool:
    if _ERROR_OR_WARNING.fullmatch(payload):
        return True
    try:
        parse_phsr(payload)
    except ProtocolError:
        return False
    return True


def _tx_shape(options: int) -> Callable[[bytes], bool]:
    def shape(payload: bytes) -> bool:
        if _ERROR_OR_WARNING.fullmatch(payload):
            return True
        try:
            parse_tx(payload, options)
        except ProtocolError:
            return False
        return True

    return shape
