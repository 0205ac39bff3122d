"""pyserial handler for ``handtool://<name>``: a live in-process emulator.

``serial.serial_for_url("handtool://polaris-1")`` returns a port whose
writes reach the emulator served by ``emulator.serve_pyserial()`` under that
name, and whose reads return what the emulator sends. Baud and format
changes and breaks are passed on to the emulator; unplugging it (the
server's ``disconnect()``) makes reads and writes raise
:class:`serial.SerialException`, as a vanished USB port does.
"""

from __future__ import annotations

import threading
import time
from typing import Any

from serial.serialutil import PortNotOpenError, SerialBase, SerialException, Timeout

__all__ = ["Serial"]


class Serial(SerialBase):
    """A pyserial port whose far side is an in-process emulator."""

    is_open: bool  # SerialBase's, typed for the checker (pyserial ships no types)

    BAUDRATES = (
        9600,
        14400,
        19200,
        38400,
        57600,
        115200,
        230400,
        460800,
        921600,
        1228739,
    )

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self._rx = bytearray()
        self._cond = threading.Condition()
        self._server: Any = None
        self._gone = False
        self._break_since: float | None = None
        super().__init__(*args, **kwargs)

    # ------------------------------------------------------------ life
    def open(self) -> None:
        from ._server import find_live

        if self.is_open:
            raise SerialException("Port is already open.")
        if self._port is None:
            raise SerialException("Port must be configured before it can be used.")
        url = str(self._port)
        if not url.startswith("handtool://"):
            raise SerialException(
                f"expected 'handtool://<emulator name>', got {url!r}."
            )
        name = url[len("handtool://") :].split("?", 1)[0].strip("/")
        server = find_live(name)
        self._gone = False
        self._rx.clear()
        server.attach(self)
        self._server = server
        self.is_open = True
        self._reconfigure_port()

    def close(self) -> None:
        server, self._server = self._server, None
        self.is_open = False
        if server is not None:
            server.detach(self)
        with self._cond:
            self._cond.notify_all()

    def _reconfigure_port(self) -> None:
        from .._emulation_transports import SerialSettings

        if self._server is not None and self.is_open:
            self._server.settings_changed(self, SerialSettings.from_pyserial(self))

    # ----------------------------------------- called by the emulator side
    def _receive(self, data: bytes) -> None:
        with self._cond:
            self._rx += data
            self._cond.notify_all()

    def _unplugged(self) -> None:
        with self._cond:
            self._gone = True
            self._server = None
            self._cond.notify_all()

    def _check(self) -> None:
        if not self.is_open:
            raise PortNotOpenError()
        if self._gone:
            raise SerialException(
                "device disconnected (the emulator unplugged this port)"
            )

    # --------------------------------------------------------------- io
    @property
    def in_waiting(self) -> int:
        self._check()
        return len(self._rx)

    def read(self, size: int = 1) -> bytes:
        self._check()
        timeout = Timeout(self._timeout)
        with self._cond:
            while len(self._rx) < size:
                if self._gone:
                    break
                left = timeout.time_left()
                if left is not None and left <= 0:
                    break
                self._cond.wait(left)
                if not self.is_open:
                    break
            if self._gone and not self._rx:
                raise SerialException(
                    "device disconnected (the emulator unplugged this port)"
                )
            data = bytes(self._rx[:size])
            del self._rx[:size]
        return data

    def write(self, data: bytes) -> int:
        self._check()
        data = bytes(data)
        server = self._server
        if server is not None:
            server.feed(self, data)
        return len(data)

    def reset_input_buffer(self) -> None:
        self._check()
        with self._cond:
            self._rx.clear()

    def reset_output_buffer(self) -> None:
        self._check()

    @property
    def out_waiting(self) -> int:
        return 0

    def cancel_read(self) -> None:
        with self._cond:
            self._cond.notify_all()

    def send_break(self, duration: float = 0.25) -> None:
        self._check()
        if self._server is not None:
            self._server.breaks(self, float(duration))
        time.sleep(duration)

    def _update_break_state(self) -> None:
        if self._break_state:
            self._break_since = time.monotonic()
        elif self._break_since is not None:
            duration, self._break_since = time.monotonic() - self._break_since, None
            if self._server is not None:
                self._server.breaks(self, duration)

    def _update_rts_state(self) -> None:
        pass

    def _update_dtr_state(self) -> None:
        pass

    @property
    def cts(self) -> bool:
        self._check()
        return True

    @property
    def dsr(self) -> bool:
        self._check()
        return True

    @property
    def ri(self) -> bool:
        self._check()
        return False

    @property
    def cd(self) -> bool:
        self._check()
        return True
