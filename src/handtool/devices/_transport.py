"""Opening the byte stream a device URL names, with errors people can act on."""

from __future__ import annotations

import array
import contextlib
import fcntl
import io
import select
import socket
import termios
from typing import Any

import serial
from serial.urlhandler.protocol_socket import Serial as _SocketSerial

from ..exceptions import DeviceError
from ._url import DeviceURL

__all__ = ["PORT_CHECKLIST", "open_transport", "selectable_fd"]

PORT_CHECKLIST = (
    "Check that:\n"
    "  - the device is plugged in and powered (and its cable carries data);\n"
    "  - the port name is right (`handtool devices` lists the serial ports found);\n"
    "  - you may open it (on Linux, add yourself to the 'dialout' group, then log in again);\n"
    "  - no other program (a serial monitor, another handtool) holds it open."
)


class _TCPSerial(_SocketSerial):
    """pyserial's ``socket://`` port, with three fixes for device drivers.

    ``in_waiting`` counts the bytes queued (pyserial reports 0 or 1, so a
    driver reading ``in_waiting`` bytes gets one byte per call),
    ``open()`` keeps what the peer sent on connect (pyserial's open flushes
    the input, so whatever a device sends first is lost when it arrives
    before that flush), and ``close()`` returns at once (pyserial sleeps
    0.3 s there).
    """

    _opening = False
    # pyserial's attributes, typed for the checker (pyserial ships no types)
    is_open: bool
    _socket: socket.socket | None

    def open(self) -> None:
        # Bytes on a fresh connection were sent after it opened: none are stale.
        self._opening = True
        try:
            super().open()
        finally:
            self._opening = False

    def reset_input_buffer(self) -> None:
        if not self._opening:
            super().reset_input_buffer()

    @property
    def in_waiting(self) -> int:
        count = super().in_waiting
        if count and self._socket is not None:
            buf = array.array("i", [0])
            with contextlib.suppress(OSError):
                fcntl.ioctl(self._socket.fileno(), termios.FIONREAD, buf)
                return max(buf[0], 1)
        return count

    def close(self) -> None:
        if self.is_open:
            sock, self._socket = self._socket, None
            if sock is not None:
                with contextlib.suppress(OSError):
                    sock.shutdown(socket.SHUT_RDWR)
                sock.close()
            self.is_open = False


def open_transport(
    url: DeviceURL, *, baudrate: int, timeout: float | None = 0.1, **kwargs: Any
) -> serial.SerialBase:
    """Open the serial-like byte stream for a device URL.

    Serial ports, TCP (through pyserial's ``socket://`` handler) and any
    pyserial URL all come back as one pyserial interface, so a driver has a
    single code path.

    Parameters
    ----------
    url : DeviceURL
        A parsed URL (see :func:`handtool.devices.parse_device_url`).
    baudrate : int
        Serial speed; ignored by TCP.
    timeout : float or None, default=0.1
        Read timeout in seconds.
    **kwargs
        Passed to :func:`serial.serial_for_url`.

    Returns
    -------
    serial.SerialBase

    Raises
    ------
    DeviceError
        When the port cannot be opened; the message carries a checklist.

    Examples
    --------
    >>> from handtool.devices import parse_device_url
    >>> port = open_transport(parse_device_url("x+pyserial://loop://"), baudrate=9600)
    >>> _ = port.write(b"ping")
    >>> port.read(4)
    b'ping'
    >>> port.close()
    """
    if url.transport == "tcp":
        host, port = url.host_port
        target = f"socket://{host}:{port}"
    else:
        target = url.target
    if target.startswith("handtool://"):
        from . import _emulation  # noqa: F401 - registers the handtool:// handler
    try:
        if url.transport == "tcp":
            tcp = _TCPSerial(None, baudrate=baudrate, timeout=timeout, **kwargs)
            tcp.port = target
            tcp.open()
            return tcp
        return serial.serial_for_url(
            target, baudrate=baudrate, timeout=timeout, **kwargs
        )
    except (serial.SerialException, OSError, ValueError) as err:
        where = "address" if url.transport == "tcp" else "port"
        raise DeviceError(
            f"cannot open {url.plugin} {where} {url.target!r} ({err}).\n"
            + PORT_CHECKLIST
        ) from err


def selectable_fd(port: serial.SerialBase) -> int | None:
    """The port's file descriptor where :func:`select.select` works on it.

    Serial ports, ptys and TCP have one; in-process pyserial URLs
    (``loop://``, ``handtool://``) do not, and give None. A driver waits on
    the descriptor for its next bytes, which returns the moment they come
    and no later than asked (a blocking read returns at the end of its read
    timeout at the earliest).

    Examples
    --------
    >>> port = serial.serial_for_url("loop://")
    >>> selectable_fd(port) is None
    True
    >>> port.close()
    """
    try:
        fd = port.fileno()
        select.select([fd], [], [], 0)
    except (AttributeError, OSError, ValueError, io.UnsupportedOperation):
        return None
    return fd
