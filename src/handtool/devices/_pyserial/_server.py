"""The in-process transport: emulators served as ``handtool://<name>``.

The server side lives here; the pyserial handler that clients open is
:mod:`.protocol_handtool`.
"""

from __future__ import annotations

import itertools
import threading
from typing import TYPE_CHECKING, Any

import serial

from .._emulation_transports import EmulatorServer, SerialSettings

if TYPE_CHECKING:
    from .._emulation import Emulator

__all__ = ["PyserialServer", "find_live", "live_emulators"]


_live_lock = threading.Lock()
_live: dict[str, PyserialServer] = {}
_names = itertools.count(1)


def live_emulators() -> dict[str, str]:
    """Names of in-process emulators served as ``handtool://<name>``.

    Returns
    -------
    dict of str to str
        Name -> emulator class name.
    """
    with _live_lock:
        return {k: type(v.emulator).__name__ for k, v in _live.items()}


class PyserialServer(EmulatorServer):
    transport = "pyserial"

    def __init__(self, emulator: Emulator, *, name: str | None) -> None:
        super().__init__(emulator)
        self.name = name or f"{emulator.name}-{next(_names)}"
        self.port: Any = None  # the attached handtool:// port object

    def _open(self) -> None:
        with _live_lock:
            if self.name in _live:
                raise ValueError(
                    f"an emulator already serves as 'handtool://{self.name}'; "
                    "pick another name or stop it first."
                )
            _live[self.name] = self
        self.address = f"handtool://{self.name}"

    def _close(self) -> None:
        with _live_lock:
            if _live.get(self.name) is self:
                del _live[self.name]
        self._unplug_port()

    def _unplug_port(self) -> None:
        port, self.port = self.port, None
        if port is not None:
            port._unplugged()

    def _drop_client(self) -> None:
        self._unplug_port()
        self._set_clients(0)

    def _send_now(self, data: bytes) -> None:
        if self.port is not None:
            self.port._receive(data)

    # called by the handler in handtool.devices._pyserial
    def attach(self, port: Any) -> None:
        with self.emulator.lock, self._wlock:  # lock order: emulator, then writes
            if self._stop.is_set() or self._held:
                raise serial.SerialException(
                    f"emulator 'handtool://{self.name}' is unplugged; call reconnect() on it."
                )
            if self.port is not None:
                raise serial.SerialException(
                    f"'handtool://{self.name}' is already open by another client; close it first."
                )
            self.port = port
            self._set_clients(1)

    def detach(self, port: Any) -> None:
        with self.emulator.lock, self._wlock:
            if self.port is port:
                self.port = None
                self._set_clients(0)

    def feed(self, port: Any, data: bytes) -> None:
        if self.port is port:
            self._deliver(data)

    def settings_changed(self, port: Any, settings: SerialSettings) -> None:
        emu = self.emulator
        if self.port is port and settings != emu.settings:
            before, emu.settings = emu.settings, settings
            emu._call(emu.on_settings, settings, before)

    def breaks(self, port: Any, duration: float) -> None:
        if self.port is port:
            self.emulator.counters["breaks"] += 1
            self.emulator._call(self.emulator.on_break, duration)


def find_live(name: str) -> PyserialServer:
    """The in-process server called ``name`` (for the pyserial handler)."""
    with _live_lock:
        server = _live.get(name)
        if server is None:
            raise serial.SerialException(
                f"no live emulator serves as 'handtool://{name}'; live ones: "
                f"{sorted(_live)!r}. Start one with emulator.serve_pyserial()."
            )
        return server
