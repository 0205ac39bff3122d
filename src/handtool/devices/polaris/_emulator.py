"""A wire-level NDI Polaris emulator: the Combined API as a state machine."""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from ..._checks import check_number
from ...timeseries import Stream
from .._emulation import Emulator
from ._codec import (
    COMM_CODES,
    ENABLED,
    INITIALISED,
    OCCUPIED,
    OPT_OUT_OF_VOLUME,
    OPT_PASSIVE_STRAYS,
    OPT_TRANSFORMS,
    ToolRecord,
    TrackingReply,
    encode_bx,
    encode_tx,
)
from ._crc import crc16, crc16_hex
from ._poses import _Bodies, default_poses
from ._rom import MAX_ROM_BYTES, rom_name

__all__ = ["PolarisEmulator", "default_poses"]

#: COMM baud digit -> bits per second.
_BAUD_OF_CODE = {code: baud for baud, code in COMM_CODES.items()}
#: Port status bits.
_PRE_INIT = {"INIT", "VER", "COMM", "RESET", "BEEP", "APIREV"}
_SETUP_ONLY = {"PHRQ", "PVWR", "PINIT", "PENA", "PDIS", "PHF", "COMM"}
_MAX_LINE = 1024


class _Error(Exception):
    def __init__(self, code: str) -> None:
        self.code = code


class _Handle:
    __slots__ = (
        "body",
        "enabled",
        "extent",
        "handle",
        "initialised",
        "priority",
        "rom",
        "stale",
    )

    def __init__(self, handle: int) -> None:
        self.handle = handle
        self.rom = bytearray(MAX_ROM_BYTES)
        self.extent = 0  # bytes of ROM written (0: unoccupied)
        self.initialised = self.enabled = self.stale = False
        self.body: str | None = None
        self.priority = "D"

    @property
    def status(self) -> int:
        return (
            (OCCUPIED if self.extent else 0)
            | (INITIALISED if self.initialised else 0)
            | (ENABLED if self.enabled else 0)
        )


class PolarisEmulator(Emulator):
    """An NDI Polaris (Spectra/Vicra/Vega) speaking the Combined API.

    A stateful CAPI machine: setup and tracking modes, port handles (PHRQ,
    PVWR upload of .rom images, PINIT, PENA, PDIS, PHF, PHSR), INIT, VER,
    COMM baud switch, TSTART/TSTOP, TX and BX replies, both command syntaxes
    (``CMD:params<CRC>`` and ``CMD params``), CRC-16 on every reply, a bad
    command CRC answered with ERROR04. The camera's frame counter runs at
    ``frame_rate`` whatever the polling; marker poses are played back from a
    ``polaris`` :class:`~handtool.timeseries.Stream` from TSTART on. A NaN
    pose, or a body in :attr:`occluded`, is reported MISSING.

    An uploaded .rom names the body it tracks: the first body whose name
    appears in the image (as :func:`synthetic_rom` writes it), else the next
    body not yet taken, in upload order. A handle with no body left stays
    MISSING.

    Parameters
    ----------
    poses : Stream, optional
        Fields ``<body>/quaternion`` (w, x, y, z, scalar first),
        ``<body>/translation`` (mm), optional ``<body>/error`` (mm) and
        ``<body>/status`` (extra port status bits). Default:
        :func:`default_poses`.
    firmware : str, default="Polaris Spectra Rev 010"
        The ``Freeze Tag:`` of the VER reply (Rev 006/007 make drivers fall
        back to TX).
    frame_rate : float, default=60.0
    serial_number : str, default="P9-EMU01"
    max_handles : int, default=9
        PHRQ answers ERROR2D once this many handles exist.
    strict_baud : bool, default=True
        Where the transport shows the host's baud (pty, pyserial), bytes
        sent at another rate than the emulator's are lost, as on a real line.
    reset_on_disconnect : bool, default=True
        Return to the power-on state when the client goes away, as if the
        device were power-cycled between sessions. A real one keeps its
        state (and a pty cannot carry the break that resets it), so pass
        False to test that.
    reset_delay : float, default=0.05
        Seconds between a break (or RESET) and the ``RESET`` reply.
    loop : bool, default=True
        Loop the poses; else hold the last one.
    clock : callable, optional
        Returns the seconds into ``poses`` to report now. Default: the time
        since TSTART. An emulated rig passes its own clock, so the tracker
        and the glove board play one session in step whenever a client
        starts tracking.
    seed : int, optional
        Seed of :attr:`faults`.

    Attributes
    ----------
    occluded : set of str
        Bodies reported MISSING whatever the poses say.
    commands : deque of str
        The last 1000 commands received, as text.

    Examples
    --------
    >>> emu = PolarisEmulator()
    >>> with emu.serve_pyserial() as address:
    ...     import serial
    ...     port = serial.serial_for_url(address, timeout=1)
    ...     _ = port.write(b"INIT:E3A5\\r")
    ...     port.read(9)
    b'OKAYA896\\r'
    """

    name = "polaris"

    def __init__(
        self,
        *,
        poses: Stream | None = None,
        firmware: str = "Polaris Spectra Rev 010",
        frame_rate: float = 60.0,
        serial_number: str = "P9-EMU01",
        max_handles: int = 9,
        strict_baud: bool = True,
        reset_on_disconnect: bool = True,
        reset_delay: float = 0.05,
        loop: bool = True,
        clock: Callable[[], float] | None = None,
        seed: int | None = None,
    ) -> None:
        super().__init__(seed=seed)
        if clock is not None and not callable(clock):
            raise ValueError(f"clock must be a callable or None, got {clock!r}.")
        self.frame_rate = check_number("frame_rate", frame_rate, what="a number of Hz")
        self.max_handles = check_number(
            "max_handles", max_handles, low=1, high=0xF5, inclusive=True, integer=True
        )
        self.firmware = firmware
        self.serial_number = serial_number
        self.strict_baud = strict_baud
        self.reset_on_disconnect = reset_on_disconnect
        self.reset_delay = reset_delay
        self.loop = loop
        self.clock = clock
        self.bodies = _Bodies(
            poses if poses is not None else default_poses(rate=frame_rate), frame_rate
        )
        self.occluded: set[str] = set()
        self.commands: deque[str] = deque(maxlen=1000)
        self.counters |= {"baud_mismatch": 0, "bad_command_crc": 0, "resets": 0}
        self._injected: list[tuple[str | None, str]] = []
        self._bad_crc = 0
        self._commands: dict[str, Callable[[str], None]] = {
            name[5:].upper(): getattr(self, name)
            for name in dir(self)
            if name.startswith("_cmd_")
        }
        self._power_on()

    @classmethod
    def from_session(cls, session: Any, **options: Any) -> PolarisEmulator:
        """An emulator replaying ``session.streams["polaris"]``.

        Parameters
        ----------
        session : object with a ``streams`` mapping
            E.g. what :func:`handtool.datasets.simulate_session` returns.
        **options
            Other constructor parameters.
        """
        streams = getattr(session, "streams", None)
        if streams is None or "polaris" not in streams:
            raise ValueError(
                f"session {session!r} has no streams['polaris']; pass poses=<Stream> instead."
            )
        return cls(poses=streams["polaris"], **options)

    # ------------------------------------------------------- state
    def _power_on(self) -> None:
        self.baud = 9600
        self.initialised = False
        self.tracking = False
        self.handles: dict[int, _Handle] = {}
        self._inbuf = bytearray()
        now = time.monotonic()
        self._frame_t0, self._frame0 = now, 0
        self._track_t0 = now

    @property
    def frame_number(self) -> int:
        """The camera's frame counter now."""
        return self._frame0 + int((time.monotonic() - self._frame_t0) * self.frame_rate)

    # ---------------------------------------------------- injection
    def inject_error(
        self, code: str, *, command: str | None = None, n: int = 1
    ) -> None:
        """Answer the next ``n`` commands (named ``command``, or any) with ``ERROR<code>``."""
        code = str(code).upper()
        if len(code) != 2 or any(c not in "0123456789ABCDEF" for c in code):
            raise ValueError(f"code must be two hex digits such as '0C', got {code!r}.")
        self.inject_reply(f"ERROR{code}", command=command, n=n)

    def inject_reply(
        self, payload: str, *, command: str | None = None, n: int = 1
    ) -> None:
        """Answer the next ``n`` commands with ``payload`` instead of running them.

        Only commands named ``command``, or any; the payload, e.g.
        ``"WARNING02"``, gets its CRC added.
        """
        self._injected.extend([(command, payload)] * n)

    def bad_crc_next(self, n: int = 1) -> None:
        """Send the next ``n`` replies with a wrong CRC."""
        self._bad_crc += n

    # -------------------------------------------------------- hooks
    def on_disconnect(self) -> None:
        """Return to the power-on state when the client goes (``reset_on_disconnect``)."""
        if self.reset_on_disconnect:
            self._power_on()

    def on_break(self, duration: float) -> None:
        """Reset, as a serial break resets the real system: a RESET reply, 9600 baud."""
        self._reset()

    def _reset(self) -> None:
        self._power_on()
        self.counters["resets"] += 1
        self.send_raw(b"RESETBE6F\r", delay=self.reset_delay)

    def on_bytes(self, data: bytes) -> None:
        """Answer the commands in bytes from the host (any chunking)."""
        host = self.settings
        if (
            self.strict_baud
            and host is not None
            and host.baudrate is not None
            and host.baudrate != self.baud
        ):
            self.counters["baud_mismatch"] += len(data)
            return
        buf = self._inbuf
        buf += data
        while True:
            cr = buf.find(b"\r")
            if cr < 0:
                if len(buf) > _MAX_LINE:
                    del buf[:]
                    self._error("02")
                return
            line = bytes(buf[:cr])
            del buf[: cr + 1]
            self._handle_line(line)

    # ------------------------------------------------------ replies
    def _reply(self, payload: bytes | str) -> None:
        if isinstance(payload, str):
            payload = payload.encode("ascii")
        crc = crc16_hex(payload)
        if self._bad_crc:
            self._bad_crc -= 1
            crc = b"%04X" % (int(crc, 16) ^ 0x5A5A)
        self.send(payload + crc + b"\r")

    def _error(self, code: str) -> None:
        self._reply(f"ERROR{code}")

    def _handle_line(self, line: bytes) -> None:
        try:
            text = line.decode("ascii")
        except UnicodeDecodeError:
            self._error("01")
            return
        self.commands.append(text)
        head = text.split(":", 1)[0].split(" ", 1)[0]
        if ":" in text and text.index(":") == len(head):
            body = text[len(head) + 1 :]
            given = body[-4:]
            want = crc16(text[:-4].encode("ascii")) if len(body) >= 4 else -1
            if (
                len(body) < 4
                or not all(c in "0123456789ABCDEFabcdef" for c in given)
                or int(given, 16) != want
            ):
                self.counters["bad_command_crc"] += 1
                self._error("04")
                return
            params = body[:-4]
        else:
            params = text[len(head) + 1 :]
        name = head
        if self._injected and self._injected[0][0] in (None, name):
            self._reply(self._injected.pop(0)[1])
            return
        handler = self._commands.get(name)
        if handler is None or not name:
            self._error("01")
            return
        if not self.initialised and name not in _PRE_INIT:
            self._error("10")
            return
        if self.tracking and name in _SETUP_ONLY:
            self._error("0C")
            return
        try:
            handler(params)
        except _Error as err:
            self._error(err.code)

    # ----------------------------------------------------- helpers
    def _handle_arg(self, params: str, *, width: int = 2) -> _Handle:
        hh = params[:width]
        if len(hh) != width or any(c not in "0123456789ABCDEFabcdef" for c in hh):
            raise _Error("07")
        h = self.handles.get(int(hh, 16))
        if h is None or h.stale:
            raise _Error("08")
        return h

    def _body_for(self, handle: _Handle) -> str | None:
        image = bytes(handle.rom[: handle.extent])
        taken = {
            h.body for h in self.handles.values() if h is not handle and not h.stale
        }
        named = rom_name(image)
        for body in self.bodies.names:
            if body == named or (not named and body.encode("ascii") in image):
                return body
        for body in self.bodies.names:
            if body not in taken:
                return body
        return None

    # ----------------------------------------------------- commands
    def _cmd_init(self, params: str) -> None:
        self.initialised = True
        self.tracking = False
        for h in self.handles.values():  # left from an earlier session
            h.stale = True
        self._reply("OKAY")

    def _cmd_reset(self, params: str) -> None:
        self._reset()

    def _cmd_beep(self, params: str) -> None:
        if params not in {"", *"123456789"}:
            raise _Error("23")
        self._reply("1")

    def _cmd_apirev(self, params: str) -> None:
        self._reply("G.001.004")

    def _cmd_ver(self, params: str) -> None:
        if params not in {"", *"012345"}:
            raise _Error("23")
        lines = [
            "Polaris Spectra Control Firmware (handtool emulator)",
            f"NDI S/N: {self.serial_number}",
            "Characterization Date: 01/01/24",
            f"Freeze Tag: {self.firmware}",
            "Freeze Date: 01/01/24",
            "(C) handtool developers; emulates the NDI Combined API",
        ]
        self._reply("\n".join(lines))

    def _cmd_comm(self, params: str) -> None:
        # <baud><data bits 0/1><parity 0/1/2><stop bits 0/1><handshake 0/1>
        if (
            len(params) != 5
            or params[0] not in _BAUD_OF_CODE
            or params[1] not in "01"
            or params[2] not in "012"
            or params[3] not in "01"
            or params[4] not in "01"
        ):
            raise _Error("23")
        self._reply("OKAY")  # at the old rate
        self.baud = _BAUD_OF_CODE[params[0]]

    def _cmd_phsr(self, params: str) -> None:
        mode = params or "00"
        if mode not in {"00", "01", "02", "03", "04"}:
            raise _Error("23")
        live = sorted(self.handles.values(), key=lambda h: h.handle)
        pick = {
            "00": lambda h: True,
            "01": lambda h: h.stale,
            "02": lambda h: not h.stale and h.extent and not h.initialised,
            "03": lambda h: not h.stale and h.initialised and not h.enabled,
            "04": lambda h: not h.stale and h.enabled,
        }[mode]
        chosen = [h for h in live if pick(h)]
        self._reply(
            f"{len(chosen):02X}"
            + "".join(f"{h.handle:02X}{h.status:03X}" for h in chosen)
        )

    def _cmd_phf(self, params: str) -> None:
        hh = params[:2]
        if len(params) != 2 or any(c not in "0123456789ABCDEFabcdef" for c in hh):
            raise _Error("07")
        if self.handles.pop(int(hh, 16), None) is None:
            raise _Error("08")
        self._reply("OKAY")

    def _cmd_phrq(self, params: str) -> None:
        if len(params) != 14:
            raise _Error("07")
        if len(self.handles) >= self.max_handles:
            raise _Error("2D")
        handle = next(h for h in range(0x0A, 0x100) if h not in self.handles)
        self.handles[handle] = _Handle(handle)
        self._reply(f"{handle:02X}")

    def _cmd_pvwr(self, params: str) -> None:
        h = self._handle_arg(params)
        addr, data = params[2:6], params[6:]
        if len(addr) != 4 or len(data) != 128:
            raise _Error("07")
        try:
            address, chunk = int(addr, 16), bytes.fromhex(data)
        except ValueError:
            raise _Error("07") from None
        if address % 64 or address + 64 > MAX_ROM_BYTES:
            raise _Error("23")
        h.rom[address : address + 64] = chunk
        h.extent = max(h.extent, address + 64)
        self._reply("OKAY")

    def _cmd_pinit(self, params: str) -> None:
        h = self._handle_arg(params)
        if len(params) != 2:
            raise _Error("07")
        if not h.extent:
            raise _Error("0D")
        h.initialised = True
        h.body = self._body_for(h)
        self._reply("OKAY")

    def _cmd_pena(self, params: str) -> None:
        h = self._handle_arg(params)
        if len(params) != 3:
            raise _Error("07")
        if params[2] not in "SDB":
            raise _Error("09")
        if not h.initialised:
            raise _Error("0E")
        h.enabled, h.priority = True, params[2]
        self._reply("OKAY")

    def _cmd_pdis(self, params: str) -> None:
        h = self._handle_arg(params)
        if not h.enabled:
            raise _Error("0F")
        h.enabled = False
        self._reply("OKAY")

    def _cmd_tstart(self, params: str) -> None:
        if params not in ("", "80"):
            raise _Error("23")
        if self.tracking:
            raise _Error("0C")
        now = time.monotonic()
        if params == "80":
            self._frame_t0, self._frame0 = now, 0
        self._track_t0 = now
        self.tracking = True
        self._reply("OKAY")

    def _cmd_tstop(self, params: str) -> None:
        if not self.tracking:
            raise _Error("0C")
        self.tracking = False
        self._reply("OKAY")

    def _options(self, params: str, *, binary: bool) -> int:
        if params == "":
            return OPT_TRANSFORMS
        if len(params) != 4 or any(c not in "0123456789ABCDEFabcdef" for c in params):
            raise _Error("07")
        opts = int(params, 16)
        allowed = (
            OPT_TRANSFORMS | OPT_OUT_OF_VOLUME | (OPT_PASSIVE_STRAYS if binary else 0)
        )
        if opts & ~allowed:
            raise _Error("23")
        if not self.tracking:
            raise _Error("0C")
        return opts

    def _tracking_reply(self) -> TrackingReply:
        frame = self.frame_number
        bodies = self.bodies
        now = time.monotonic() - self._track_t0 if self.clock is None else self.clock()
        i = bodies.index(now, self.loop)
        records = []
        for h in sorted(self.handles.values(), key=lambda x: x.handle):
            if h.stale or not h.initialised:
                continue
            if not h.enabled:
                records.append(ToolRecord(h.handle, "disabled"))
                continue
            status = h.status
            body = h.body
            if body is None or body in self.occluded:
                records.append(
                    ToolRecord(h.handle, "missing", port_status=status, frame=frame)
                )
                continue
            q, p = bodies.q[body][i], bodies.p[body][i]
            status |= int(bodies.s[body][i])
            if not (np.all(np.isfinite(q)) and np.all(np.isfinite(p))):
                records.append(
                    ToolRecord(h.handle, "missing", port_status=status, frame=frame)
                )
                continue
            err = float(bodies.e[body][i])
            records.append(
                ToolRecord(
                    h.handle,
                    "ok",
                    tuple(q.tolist()),
                    tuple(p.tolist()),
                    err,
                    status,
                    frame,
                )
            )
        return TrackingReply(tuple(records), 0)

    def _cmd_tx(self, params: str) -> None:
        opts = self._options(params, binary=False)
        self._reply(encode_tx(self._tracking_reply(), opts))

    def _cmd_bx(self, params: str) -> None:
        opts = self._options(params, binary=True)
        frame = encode_bx(self._tracking_reply(), opts)
        if self._bad_crc:
            self._bad_crc -= 1
            frame = frame[:-2] + bytes((frame[-2] ^ 0x5A, frame[-1] ^ 0x5A))
        self.send(frame)
