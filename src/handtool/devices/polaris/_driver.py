"""The NDI Polaris driver: a Combined API session over pyserial or TCP."""

from __future__ import annotations

import contextlib
import numbers
import os
import threading
import time
import warnings
from collections.abc import Mapping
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
from ._errors import PolarisWarning, error_from_reply, warning_from_reply
from ._frame import PolarisFrame, ToolPose, _parse_tools
from ._rom import load_rom

__all__ = ["TX_FIRMWARE", "Polaris", "PolarisFrame", "ToolPose"]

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
}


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
        Polls in a row without a reply before the device counts as lost
        (at least 1).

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
        self._sent_at: float | None = None
        self._next_poll = 0.0
        self._last_frame: int | None = None
        self._timeouts = 0
        self._rx_at = 0.0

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
        self._port = open_transport(self.url, baudrate=9600, timeout=0.02)
        try:
            self._start_session()
        except BaseException:
            self._close_port()
            raise

    def _start_session(self) -> None:
        if self.serial_line and self.reset is True:
            self._break_reset()
        try:
            self._command("INIT", timeout=self.init_timeout)
        except DeviceError:
            if not self.serial_line or self.reset is False:
                raise
            self._break_reset()
            self._command("INIT")
        time.sleep(self.init_delay)
        self.version_text = self._command("VER", "0").payload.decode("ascii", "replace")
        self.firmware = freeze_tag(self.version_text)
        if self.serial_line and self.baud != 9600:
            self._command("COMM", f"{COMM_CODES[self.baud]}0000")
            time.sleep(self.comm_delay)
            self._port.baudrate = self.baud
        for handle, _ in parse_phsr(self._command("PHSR", "01").payload):
            self._command("PHF", f"{handle:02X}")
        self.handles = {}
        for name, rom in self._roms.items():
            reply = self._command("PHRQ", "*********1****").payload
            try:
                handle = int(reply[:2], 16)
            except ValueError:
                raise ProtocolError(
                    f"PHRQ answered {reply!r}, not a 2-hex handle.", raw=reply
                ) from None
            self.handles[name] = handle
            for address, data in hex_chunks(rom):
                self._command("PVWR", f"{handle:02X}{address:04X}{data}")
        for handle in self.handles.values():
            self._command("PINIT", f"{handle:02X}")
        for handle in self.handles.values():
            self._command("PENA", f"{handle:02X}{self.priority}")
        self._command("TSTART", "80" if self.reset_frame_counter else "")
        self._tracking = True
        tx = self.poll == "tx" or (
            self.poll == "auto" and self.firmware.lower() in TX_FIRMWARE
        )
        self.mode = "tx" if tx else "bx"
        self.reply_options = check_options(self.reply_options, binary=not tx)
        self._poll_command = encode_command(
            self.mode.upper(), f"{self.reply_options:04X}", crc=self.crc
        )
        self._poll_text = f"{self.mode.upper()}:{self.reply_options:04X}"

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
                    if self._sent_at is not None:
                        # A poll in flight: take its answer first, so that it
                        # is neither logged as stale nor taken for TSTOP's.
                        wait = min(self.reply_timeout, 0.25)
                        self._wait_reply(time.monotonic() + wait, self._poll_text)
                        self._sent_at = None
                    self._command("TSTOP", timeout=min(self.reply_timeout, 0.5))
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
        while True:
            replies = self._reader.feed(self._read_some(0.0))
            if not replies:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                replies = self._reader.feed(self._read_some(min(left, 0.05)))
            if replies:
                for extra in replies[1:]:
                    self._record_corrupt(
                        extra.payload, f"unexpected extra reply to {command!r}"
                    )
                return replies[0]

    def _command(
        self, name: str, params: str = "", *, timeout: float | None = None
    ) -> Reply:
        """Send one command and return its (non-error) reply."""
        if self._lost is not None:
            raise self._still_lost()
        text = f"{name}:{params}"
        self._drain_stale(text)
        self._write(encode_command(name, params, crc=self.crc))
        wait = self.reply_timeout if timeout is None else timeout
        reply = self._wait_reply(time.monotonic() + wait, text)
        if reply is None:
            self._reader.finish()
            raise DeviceError(
                f"the Polaris at {self.url.target!r} did not answer {text!r} within {wait} s. "
                "Is it powered and on this port, at the right baud rate?\n"
                + PORT_CHECKLIST
            )
        if not reply.binary:
            err = error_from_reply(reply.payload, text)
            if err is not None:
                raise err
            warning = warning_from_reply(reply.payload, text)
            if warning is not None:
                self.warnings.append(warning)
                warnings.warn(warning, stacklevel=3)
        return reply

    # -------------------------------------------------------------- frames
    def _read_frame(self, timeout: float | None) -> Frame | None:
        with self._io_lock:
            return self._poll_frame(timeout)

    def _poll_frame(self, timeout: float | None) -> Frame | None:
        if not self._is_open:  # closed, from another thread
            return None
        if self._lost is not None:
            raise self._still_lost()
        deadline = None if timeout is None else time.monotonic() + timeout
        period = 1.0 / self.frame_rate
        while True:
            if not self._is_open:  # close() is waiting for this read
                return None
            now = time.monotonic()
            if self._sent_at is None:
                wait = self._next_poll - now
                if wait > 0:
                    if deadline is not None and now + wait > deadline:
                        if deadline > now:
                            time.sleep(deadline - now)
                        return None
                    time.sleep(wait)
                    continue
                self._drain_stale(self._poll_text)
                self._write(self._poll_command)
                self._sent_at = now
            left = self._sent_at + self.reply_timeout - time.monotonic()
            if deadline is not None:
                left = min(left, deadline - time.monotonic())
            corrupt_before = self._reader.corrupt
            data = self._read_some(max(min(left, _IDLE_GAP), 0.0))
            replies = self._reader.feed(data)
            if data:  # stamped after parsing: a slow parse is not a silent line
                self._rx_at = time.monotonic()
            if (
                not replies
                and self._reader.pending
                and time.monotonic() - self._rx_at > _IDLE_GAP
            ):
                # A stall of this thread looks like a silent line too: take
                # what has arrived meanwhile before cutting the reply short.
                more = self._read_some(0.0)
                if more:
                    replies = self._reader.feed(more)
                    self._rx_at = time.monotonic()
                else:
                    replies = self._reader.finish()  # the rest is not coming
            if not replies:
                if self._reader.corrupt > corrupt_before and not self._reader.pending:
                    self._sent_at = None  # answered with bad bytes: ask again now
                    continue
                if time.monotonic() - self._sent_at >= self.reply_timeout:
                    self._poll_timed_out()
                    continue
                if deadline is not None and time.monotonic() >= deadline:
                    return None
                continue
            self._sent_at = None
            self._timeouts = 0
            for extra in replies[1:]:
                self._record_corrupt(
                    extra.payload, f"unexpected extra reply to {self._poll_text!r}"
                )
            frame = self._frame_from(replies[0], period)
            if frame is not None:
                return frame

    def _poll_timed_out(self) -> None:
        for reply in self._reader.finish():
            self._record_corrupt(reply.payload, f"late reply to {self._poll_text!r}")
        self._record_corrupt(
            b"", f"no reply to {self._poll_text!r} within {self.reply_timeout} s"
        )
        self._sent_at = None
        self._timeouts += 1
        if self._timeouts >= self.max_timeouts:
            raise self._lose(
                TimeoutError(f"{self._timeouts} polls in a row without a reply")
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
                raise err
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
            self.stats.duplicates += 1
            self._next_poll = time.monotonic() + period / 8
            return None
        if last is not None and counter > last + 1:
            self.stats.dropped += counter - last - 1
        self._last_frame = counter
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
