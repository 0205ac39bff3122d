"""The setup commands of a Combined API session, each retried until it works."""

from __future__ import annotations

import re
import time
import warnings
from collections.abc import Callable
from typing import TYPE_CHECKING

import serial

from ...exceptions import DeviceError, ProtocolError
from .._transport import PORT_CHECKLIST
from ._codec import (
    COMM_CODES,
    OCCUPIED,
    Reply,
    check_options,
    encode_command,
    freeze_tag,
    hex_chunks,
    parse_phsr,
    parse_tx,
)
from ._errors import ERROR_CODES, error_from_reply, warning_from_reply

if TYPE_CHECKING:
    from .._url import DeviceURL
    from ._errors import PolarisWarning
    from ._reader import ReplyReader

__all__ = ["TX_FIRMWARE", "SetupSession"]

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
IDLE_GAP = 0.05
#: Setup commands whose retry may find the first try done (its reply was
#: lost): these ERROR codes then mean success.
_DONE_ON_RETRY = {"PHF": {"08"}, "TSTART": {"0C"}, "TSTOP": {"0C"}}
_ERROR_OR_WARNING = re.compile(rb"(?:ERROR|WARNING)[0-9A-Fa-f]{2}")
_OKAY = re.compile(rb"OKAY|(?:ERROR|WARNING)[0-9A-Fa-f]{2}")
_HANDLE = re.compile(rb"[0-9A-Fa-f]{2}|(?:ERROR|WARNING)[0-9A-Fa-f]{2}")
_okay_shape = _OKAY.fullmatch
_handle_shape = _HANDLE.fullmatch


class SetupSession:
    """INIT ... TSTART for :class:`~handtool.devices.polaris.Polaris`.

    A mixin: the driver holds the port, the reply reader and the options;
    this part sends the setup commands, retries them and says what went
    wrong.
    """

    if TYPE_CHECKING:  # what the driver holds and does (see Polaris)
        url: DeviceURL
        serial_line: bool
        baud: int
        poll: str
        crc: bool
        priority: str
        reset: str | bool
        reset_frame_counter: bool
        reply_timeout: float
        init_timeout: float
        reset_timeout: float
        comm_delay: float
        init_delay: float
        break_duration: float
        setup_tries: int
        warnings: list[PolarisWarning]
        _port: serial.SerialBase | None
        _roms: dict[str, bytes]
        _reader: ReplyReader
        _lost: DeviceError | None
        _command_rtt: float | None
        _srtt: float | None
        _rttvar: float
        _tracking: bool
        reply_options: int
        mode: str
        handles: dict[str, int]
        _poll_command: bytes
        _poll_text: str

        def _read_some(self, wait: float) -> bytes: ...
        def _write(self, data: bytes) -> None: ...
        def _lose(self, err: BaseException) -> DeviceError: ...
        def _still_lost(self) -> DeviceError: ...
        def _record_corrupt(self, raw: bytes, reason: str) -> None: ...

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
        retried = False
        for name, rom in self._roms.items():
            reply = self._command("PHRQ", "*********1****").payload
            retried |= self._command_tries > 1
            handle = int(reply[:2], 16)  # the shape was checked
            self.handles[name] = handle
            for address, data in hex_chunks(rom):
                self._command("PVWR", f"{handle:02X}{address:04X}{data}")
        if retried:
            self._free_spare_handles()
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
        # (BX: an ASCII reply can only be an ERROR or a WARNING)
        self._reader.expect = (
            _tx_shape(self.reply_options) if tx else _ERROR_OR_WARNING.fullmatch
        )

    def _free_spare_handles(self) -> None:
        """Free what a retried PHRQ left: its lost first try got a handle too.

        Such a handle holds no tool definition (not occupied), unlike ours
        and a wired tool's.
        """
        ours = set(self.handles.values())
        for handle, status in parse_phsr(self._command("PHSR", "00").payload):
            if handle not in ours and not status & OCCUPIED:
                self._command("PHF", f"{handle:02X}")

    def _init(self) -> None:
        """INIT, where the device may be: at 9600 baud (powered up, or after a
        break) or, on a serial line, at the working rate an earlier session
        left it at (a cable pulled and plugged back in)."""
        port = self._port
        assert port is not None
        rates = [9600]
        if self.serial_line and self.baud != 9600:
            # Where this driver left it last first (a reconnection).
            rates = [9600, self.baud] if self._left_at == 9600 else [self.baud, 9600]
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
                self._left_at = self.baud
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
                self._left_at = 9600
                return
            self._record_corrupt(reply.payload, "reply before RESET after a break")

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
            elif self._reader.pending and time.monotonic() - quiet_since > 4 * IDLE_GAP:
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
            self._command_tries = attempt + 1  # how many the reply took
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


def _shape_of(name: str) -> Callable[[bytes], object] | None:
    """The payload shape of a setup command's reply (``ERRORxx`` included)."""
    if name in ("PHRQ",):
        return _handle_shape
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
