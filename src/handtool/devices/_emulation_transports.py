"""The transports behind :mod:`handtool.devices._emulation`: pty, TCP, pyserial.

See :mod:`handtool.devices._emulation` for what each one can show an
emulator. Servers are created by ``Emulator.serve_*``, not directly.
"""

from __future__ import annotations

import contextlib
import ctypes
import heapq
import itertools
import os
import select
import socket
import termios
import threading
import time
import tty
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Self

import serial

if TYPE_CHECKING:
    from ._emulation import Emulator

__all__ = ["EmulatorServer", "PtyServer", "SerialSettings", "TcpServer"]

_BAUDS = {
    getattr(termios, f"B{b}"): b
    for b in (
        *(50, 75, 110, 134, 150, 200, 300, 600, 1200, 1800, 2400, 4800, 9600),
        *(19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000, 921600),
        *(1000000, 1152000, 1500000, 2000000, 2500000, 3000000, 3500000, 4000000),
    )
    if hasattr(termios, f"B{b}")
}
_CSIZE = {termios.CS5: 5, termios.CS6: 6, termios.CS7: 7, termios.CS8: 8}
#: Bytes kept for a client that does not read before output is discarded.
_MAX_PENDING = 1 << 16


@dataclass(frozen=True, slots=True)
class SerialSettings:
    """Line settings of the host side, as far as the transport shows them.

    Parameters
    ----------
    baudrate : int or None
        Bits per second; ``None`` for a rate termios has no constant for.
    bytesize : int, default=8
    parity : {"N", "E", "O", "M", "S"}, default="N"
    stopbits : float, default=1
    rtscts : bool, default=False
    xonxoff : bool, default=False
    """

    baudrate: int | None
    bytesize: int = 8
    parity: str = "N"
    stopbits: float = 1
    rtscts: bool = False
    xonxoff: bool = False

    @classmethod
    def from_termios(cls, attrs: list[Any]) -> SerialSettings:
        """Read settings from a ``termios.tcgetattr`` list."""
        iflag, cflag, ospeed = attrs[0], attrs[2], attrs[5]
        parity = "N"
        if cflag & termios.PARENB:
            parity = "O" if cflag & termios.PARODD else "E"
        return cls(
            baudrate=_BAUDS.get(ospeed),
            bytesize=_CSIZE.get(cflag & termios.CSIZE, 8),
            parity=parity,
            stopbits=2 if cflag & termios.CSTOPB else 1,
            rtscts=bool(cflag & getattr(termios, "CRTSCTS", 0)),
            xonxoff=bool(iflag & termios.IXON),
        )

    @classmethod
    def from_pyserial(cls, port: serial.SerialBase) -> SerialSettings:
        """Read settings from a pyserial port object."""
        return cls(
            baudrate=int(port.baudrate),
            bytesize=int(port.bytesize),
            parity=str(port.parity),
            stopbits=float(port.stopbits),
            rtscts=bool(port.rtscts),
            xonxoff=bool(port.xonxoff),
        )


class EmulatorServer:
    """A running transport for one emulator; stop it, or use ``with``.

    Attributes
    ----------
    transport : {"pty", "tcp", "pyserial"}
    address : str
        Slave path (pty), ``host:port`` (tcp) or ``handtool://name``.
    """

    transport: ClassVar[str] = ""

    def __init__(self, emulator: Emulator) -> None:
        if emulator.server is not None:
            raise RuntimeError(
                f"{emulator.name} emulator is already serving on "
                f"{emulator.server.address!r}; stop that server first."
            )
        self.emulator = emulator
        self.address: str = ""
        self._clients = 0
        self._held = False
        self._stop = threading.Event()
        self._heap: list[tuple[float, int, bytes]] = []
        self._last_due = 0.0  # the latest due time queued
        self._seq = itertools.count()
        self._wlock = threading.RLock()
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_w, False)
        self._thread = threading.Thread(
            target=self._run, daemon=True, name=f"{emulator.name}-{self.transport}"
        )

    # ---------------------------------------------------------- public
    @property
    def connected(self) -> bool:
        """Whether a client is connected now."""
        return self._clients > 0

    def device_url(self, plugin: str) -> str:
        """The URL for :func:`handtool.devices.open`, e.g. ``polaris+tcp://...``."""
        sep = {"pty": "://", "tcp": "+tcp://", "pyserial": "+pyserial://"}[
            self.transport
        ]
        return f"{plugin}{sep}{self.address}"

    def start(self) -> Self:
        """Open the transport and start the serving thread; returns ``self``.

        If the transport cannot be opened (a busy port, a taken name), every
        descriptor made so far is closed again and the error is raised.
        """
        try:
            self._open()
        except BaseException:
            with contextlib.suppress(Exception):
                self._close()
            self._close_wake_pipe()
            raise
        self.emulator.server = self
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving and release the transport. Safe to call twice."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._wake()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(5)
        self._set_clients(0)
        self._close()
        self._close_wake_pipe()
        if self.emulator.server is self:
            self.emulator.server = None

    def disconnect(self, *, hold: bool = False) -> None:
        """Drop the client, as if its cable were pulled.

        With ``hold=True`` no client can connect again until
        :meth:`reconnect`. A pty is closed and replaced by a new one (a new
        path, or the same ``link``).
        """
        with self.emulator.lock, self._wlock:  # lock order: emulator, then writes
            self._held = hold
            self._heap.clear()
            self._drop_client()
        self._wake()

    def reconnect(self) -> None:
        """End a held disconnect: clients may connect again."""
        with self.emulator.lock, self._wlock:
            self._held = False
            self._replug()
        self._wake()

    def write(self, data: bytes, delay: float = 0.0) -> None:
        """Queue bytes for the client, now or after ``delay`` s.

        Bytes keep their order, as on a line: bytes written while delayed
        ones are still queued go out after them.
        """
        if not data:
            return
        with self._wlock:
            now = time.monotonic()
            due = now + delay
            if self._heap:  # behind what waits, overdue or not
                due = max(due, self._last_due)
            if self._heap or delay > 0:
                self._last_due = due
                heapq.heappush(self._heap, (due, next(self._seq), data))
                self._wake()
            else:
                self._emit(data)

    def _emit(self, data: bytes) -> None:
        """Send bytes to the client now (or count them lost); ``_wlock`` held."""
        if self._clients > 0:
            self.emulator.counters["bytes_out"] += len(data)
            self._send_now(data)
        else:
            self.emulator.counters["discarded"] += len(data)

    def __enter__(self) -> str:
        return self.address

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.address!r} connected={self.connected}>"

    # ------------------------------------------------- for subclasses
    def _open(self) -> None:
        """Create the transport and set :attr:`address`."""

    def _close(self) -> None:
        """Release the transport."""

    def _drop_client(self) -> None:
        self._set_clients(0)

    def _replug(self) -> None:
        """Undo a held disconnect."""

    def _send_now(self, data: bytes) -> None:
        raise NotImplementedError

    def _fds(self) -> tuple[list[int], list[int]]:
        """File descriptors to wait on for reading and writing."""
        return [], []

    def _ready(self, readable: list[int], writable: list[int]) -> None:
        """Handle ready descriptors."""

    def _poll(self) -> None:
        """Called on every wake-up (settings polling)."""

    # ----------------------------------------------------------- loop
    def _set_clients(self, n: int) -> None:
        # Runs the connect hooks, which take the emulator's lock: a caller that
        # holds _wlock must have taken the emulator's lock first (the order the
        # emulator's own sends use), or the two threads deadlock.
        before, self._clients = self._clients, n
        emu = self.emulator
        if before == 0 and n > 0:
            emu.counters["connects"] += 1
            emu._call(emu.on_connect)
        elif before > 0 and n == 0:
            # Output still queued (a delayed reply, a split's tail) was meant
            # for the client that left, not for the next one.
            with self._wlock:
                emu.counters["discarded"] += sum(len(d) for _, _, d in self._heap)
                self._heap.clear()
            emu.counters["disconnects"] += 1
            emu._call(emu.on_disconnect)

    def _deliver(self, data: bytes) -> None:
        emu = self.emulator
        emu.counters["bytes_in"] += len(data)
        emu._call(emu.on_bytes, data)

    def _wake(self) -> None:
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")

    def _close_wake_pipe(self) -> None:
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)

    def _run(self) -> None:
        emu = self.emulator
        interval = emu.tick_interval
        next_tick = time.monotonic() + (interval or 0)
        while not self._stop.is_set():
            now = time.monotonic()
            with self._wlock:
                while self._heap and self._heap[0][0] <= now:
                    _, _, data = heapq.heappop(self._heap)
                    self._emit(data)
                due = self._heap[0][0] if self._heap else now + 0.05
            if interval:
                if now >= next_tick:
                    emu._call(emu.on_tick, time.monotonic_ns())
                    next_tick = max(next_tick + interval, now)
                due = min(due, next_tick)
            rfds, wfds = self._fds()
            try:
                r, w, _ = select.select(
                    [self._wake_r, *rfds], wfds, [], max(0.0, due - time.monotonic())
                )
            except (OSError, ValueError):
                if self._stop.is_set():
                    break
                time.sleep(0.01)
                continue
            if self._wake_r in r:
                with contextlib.suppress(OSError):
                    os.read(self._wake_r, 4096)
                r.remove(self._wake_r)
            self._poll()
            if r or w:
                self._ready(r, w)


class _FdWriter:
    """Non-blocking writes to one descriptor with a bounded backlog."""

    def __init__(self, emulator: Emulator) -> None:
        self.emulator = emulator
        self.pending = bytearray()

    def write(self, fd: int, data: bytes) -> None:
        self.pending += data
        self.flush(fd)

    def flush(self, fd: int) -> None:
        try:
            while self.pending:
                n = os.write(fd, self.pending)
                del self.pending[:n]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            # The client went away (reset, broken pipe, pty hung up): what it
            # did not take is lost, as on a real line. The serving loop sees
            # the descriptor's end on its next read and drops the client.
            self.emulator.counters["discarded"] += len(self.pending)
            self.pending.clear()
        excess = len(self.pending) - _MAX_PENDING
        if excess > 0:
            del self.pending[:excess]
            self.emulator.counters["discarded"] += excess


class _Inotify:
    """Counts opens and closes of a file through Linux inotify (or gives up)."""

    IN_OPEN, IN_CLOSE_WRITE, IN_CLOSE_NOWRITE = 0x20, 0x08, 0x10

    def __init__(self, path: str) -> None:
        self.fd = -1
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            fd = libc.inotify_init1(os.O_NONBLOCK | os.O_CLOEXEC)
            mask = self.IN_OPEN | self.IN_CLOSE_WRITE | self.IN_CLOSE_NOWRITE
            if fd >= 0 and libc.inotify_add_watch(fd, os.fsencode(path), mask) >= 0:
                self.fd = fd
            elif fd >= 0:
                os.close(fd)
        except (OSError, AttributeError):
            self.fd = -1

    def read_delta(self) -> int:
        """Opens minus closes since the last call."""
        delta = 0
        try:
            buf = os.read(self.fd, 4096)
        except (BlockingIOError, OSError):
            return 0
        pos = 0
        while pos + 16 <= len(buf):
            mask = int.from_bytes(buf[pos + 4 : pos + 8], "little")
            length = int.from_bytes(buf[pos + 12 : pos + 16], "little")
            delta += bool(mask & self.IN_OPEN) - bool(
                mask & (self.IN_CLOSE_WRITE | self.IN_CLOSE_NOWRITE)
            )
            pos += 16 + length
        return delta

    def close(self) -> None:
        if self.fd >= 0:
            with contextlib.suppress(OSError):
                os.close(self.fd)
            self.fd = -1


class PtyServer(EmulatorServer):
    transport = "pty"

    def __init__(
        self, emulator: Emulator, *, link: str | os.PathLike[str] | None
    ) -> None:
        super().__init__(emulator)
        self.link = os.fspath(link) if link is not None else None
        self.master = self.slave = -1
        self.slave_path = ""
        self._watch: _Inotify | None = None
        self._writer = _FdWriter(emulator)

    def stop(self) -> None:
        super().stop()
        if self.link and os.path.islink(self.link):
            with contextlib.suppress(OSError):
                os.unlink(self.link)

    def _open(self) -> None:
        self.master, self.slave = os.openpty()
        try:
            self._setup_pty()
        except BaseException:
            self._close()
            raise
        if self._watch is None or self._watch.fd < 0:
            self._set_clients(1)

    def _setup_pty(self) -> None:
        tty.setraw(self.slave)
        attrs = termios.tcgetattr(self.slave)
        attrs[4] = attrs[5] = termios.B9600
        termios.tcsetattr(self.slave, termios.TCSANOW, attrs)
        os.set_blocking(self.master, False)
        self.slave_path = os.ttyname(self.slave)
        self._watch = _Inotify(self.slave_path)
        self._opens = 0
        if self.link:
            tmp = f"{self.link}.{os.getpid()}.tmp"
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            os.symlink(self.slave_path, tmp)
            try:
                os.replace(tmp, self.link)
            except OSError:
                with contextlib.suppress(OSError):
                    os.unlink(tmp)
                raise
        self.address = self.link or self.slave_path
        self.emulator.settings = SerialSettings.from_termios(attrs)

    def _close(self) -> None:
        if self._watch is not None:
            self._watch.close()
        for fd in (self.master, self.slave):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self.master = self.slave = -1
        self._writer.pending.clear()

    def _drop_client(self) -> None:
        self._set_clients(0)
        self._close()
        if not self._held:
            self._open()

    def _replug(self) -> None:
        if self.master < 0:
            self._open()

    def _send_now(self, data: bytes) -> None:
        if self.master >= 0:
            self._writer.write(self.master, data)

    def _fds(self) -> tuple[list[int], list[int]]:
        if self.master < 0:
            return [], []
        rfds = [self.master]
        if self._watch is not None and self._watch.fd >= 0:
            rfds.append(self._watch.fd)
        return rfds, [self.master] if self._writer.pending else []

    def _poll(self) -> None:
        if self.slave < 0:
            return
        # Opens first, then settings, then data: a client's open and its
        # tcsetattr happen before it writes.
        if self._watch is not None and self._watch.fd >= 0:
            delta = self._watch.read_delta()
            if delta:
                self._count_opens(delta)
        try:
            now = SerialSettings.from_termios(termios.tcgetattr(self.slave))
        except termios.error:
            return
        before = self.emulator.settings
        if now != before:
            self.emulator.settings = now
            self.emulator._call(self.emulator.on_settings, now, before)

    def _count_opens(self, delta: int) -> None:
        with self.emulator.lock, self._wlock:
            self._opens = max(0, self._opens + delta)
            if self._opens == 0 and self._clients:
                # The last client closed: the OS would drop what it did not
                # read, and so do we.
                with contextlib.suppress(termios.error):
                    termios.tcflush(self.slave, termios.TCIFLUSH)
                self._writer.pending.clear()
            self._set_clients(1 if self._opens else 0)

    def _ready(self, readable: list[int], writable: list[int]) -> None:
        with self._wlock:
            if self.master in writable:
                self._writer.flush(self.master)
        if self.master in readable:
            try:
                data = os.read(self.master, 65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            if data:
                self._deliver(data)


class TcpServer(EmulatorServer):
    transport = "tcp"

    def __init__(self, emulator: Emulator, *, host: str, port: int) -> None:
        super().__init__(emulator)
        self.host, self.port = host, port
        self.listener: socket.socket | None = None
        self.client: socket.socket | None = None
        self._writer = _FdWriter(emulator)

    def _open(self) -> None:
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((self.host, self.port))
        except OSError:
            sock.close()
            raise
        sock.listen(4)
        sock.setblocking(False)
        self.listener = sock
        self.port = sock.getsockname()[1]
        host = f"[{self.host}]" if family == socket.AF_INET6 else self.host
        self.address = f"{host}:{self.port}"

    def _close(self) -> None:
        self._close_client()
        if self.listener is not None:
            self.listener.close()
            self.listener = None

    def _close_client(self) -> None:
        if self.client is not None:
            with contextlib.suppress(OSError):
                self.client.shutdown(socket.SHUT_RDWR)
            self.client.close()
            self.client = None
        self._writer.pending.clear()

    def _drop_client(self) -> None:
        self._close_client()
        self._set_clients(0)

    def _send_now(self, data: bytes) -> None:
        if self.client is not None:
            self._writer.write(self.client.fileno(), data)

    def _fds(self) -> tuple[list[int], list[int]]:
        rfds = [] if self.listener is None else [self.listener.fileno()]
        wfds = []
        if self.client is not None:
            rfds.append(self.client.fileno())
            if self._writer.pending:
                wfds.append(self.client.fileno())
        return rfds, wfds

    def _ready(self, readable: list[int], writable: list[int]) -> None:
        # The current client first: a client that closed and a new one that
        # connects can both be ready at once, and the new one must not be
        # turned away for a client that is already gone.
        client = self.client
        if client is not None:
            if client.fileno() in writable:
                with self._wlock:
                    self._writer.flush(client.fileno())
            if client.fileno() in readable:
                try:
                    data = client.recv(65536)
                except (BlockingIOError, InterruptedError):
                    data = None
                except OSError:
                    data = b""
                if data:
                    self._deliver(data)
                elif data is not None:
                    with self.emulator.lock, self._wlock:
                        self._drop_client()
        if self.listener is not None and self.listener.fileno() in readable:
            with contextlib.suppress(BlockingIOError):
                conn, _ = self.listener.accept()
                if self.client is not None and self._client_gone():
                    with self.emulator.lock, self._wlock:
                        self._drop_client()
                if self.client is not None or self._held:
                    conn.close()  # one client at a time; none while unplugged
                else:
                    conn.setblocking(False)
                    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                    with self.emulator.lock, self._wlock:
                        self.client = conn
                        self._set_clients(1)

    def _client_gone(self) -> bool:
        """Whether the current client has closed (its EOF not read yet)."""
        try:
            return self.client.recv(1, socket.MSG_PEEK) == b""  # type: ignore[union-attr]
        except (BlockingIOError, InterruptedError):
            return False
        except OSError:
            return True
