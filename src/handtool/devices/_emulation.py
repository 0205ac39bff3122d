"""Emulators: a device's far side, on a real byte stream.

An emulator is a protocol object (a subclass of :class:`Emulator`) that sits
on the far side of a real byte stream and speaks the device's wire protocol.
The driver under test is the production driver; nothing in it knows it talks
to an emulator.

Writing an emulator
-------------------
Subclass :class:`Emulator` and override the hooks you need. Every hook runs
with the emulator's lock held (``self.lock``), so an emulator needs no
locking of its own. Which thread runs a hook depends on the transport:

- pty and TCP: the server's serving thread runs every hook the client
  causes (bytes, opens and closes, settings);
- pyserial (in process): :meth:`~Emulator.on_bytes`,
  :meth:`~Emulator.on_connect`, :meth:`~Emulator.on_disconnect`,
  :meth:`~Emulator.on_settings` and :meth:`~Emulator.on_break` run
  synchronously in the client's thread, inside its ``write()``, ``open()``,
  ``close()``, settings change or break (so a reply that ``on_bytes`` sends
  without delay can be read as soon as ``write()`` returns);
- on every transport, :meth:`~Emulator.on_tick` and delayed output run in
  the serving thread, and the :meth:`~Emulator.on_disconnect` caused by
  :meth:`EmulatorServer.disconnect` or :meth:`EmulatorServer.stop` runs in
  the thread that calls it.

::

    class EchoEmulator(Emulator):
        name = "echo"
        tick_interval = 0.01                      # None (default): no ticks

        def on_bytes(self, data: bytes) -> None:  # bytes from the host
            self.send(data.upper())               # one message; faults apply

        def on_tick(self, now_ns: int) -> None:   # every tick_interval seconds
            ...                                   # stream frames unasked

Hooks: :meth:`~Emulator.on_bytes` (required), :meth:`~Emulator.on_tick`,
:meth:`~Emulator.on_connect`, :meth:`~Emulator.on_disconnect`,
:meth:`~Emulator.on_settings` (the host changed baud/format, where the
transport shows it) and :meth:`~Emulator.on_break`. Output:
:meth:`~Emulator.send` (one message, through :attr:`Emulator.faults`) and
:meth:`~Emulator.send_raw` (bypasses faults, optional delay).

Serving it
----------
One emulator serves one transport at a time. Each ``serve_*`` starts a
daemon thread at once and returns an :class:`EmulatorServer`, which is also a
context manager whose ``with`` value is the address:

- ``emu.serve_pty(link=None)``: a pseudo-terminal; the address is the slave
  path (``/dev/pts/N``), which any serial client opens, C libraries included.
  ``link`` makes a symlink at that path (stable across
  :meth:`~EmulatorServer.disconnect`, which replaces the pty).
- ``emu.serve_tcp(port=0, host="127.0.0.1")``: a TCP server, one client at a
  time (a second one is closed at once); clients may reconnect after a
  disconnect. It binds 127.0.0.1 unless another host is asked for explicitly.
- ``emu.serve_pyserial(name=None)``: in process; the address is
  ``handtool://<name>``, which :func:`serial.serial_for_url` opens, so
  ``<plugin>+pyserial://handtool://<name>`` device URLs work.

``server.device_url("polaris")`` gives the URL for :func:`handtool.devices.open`.
:func:`serve_forever` is what ``handtool emulate`` calls: it prints the
address as the first line on stdout, then serves until interrupted;
:func:`emulator_class` finds a plugin's emulator (``Device.emulator``)::

    serve_forever(emulator_class("polaris")(), "tcp", port=8765)

What each transport can show the emulator
-----------------------------------------
=================  =======  =======  ==========================================
                   pty      tcp      pyserial
=================  =======  =======  ==========================================
baud, stop bits,   yes      no       yes (every ``_reconfigure_port``)
flow control
data bits, parity  no [2]   no       yes
break              **no**   no       yes, with its duration
client open/close  yes [1]  yes      yes
=================  =======  =======  ==========================================

A pty is read with ``tcgetattr`` on the slave, so the emulator sees what the
host set. Linux ptys implement neither break (``tcsendbreak`` is a silent
no-op) nor modem lines (``TIOCMGET`` fails with ENOTTY, which ndicapi takes
as "DSR present"). [2] Linux forces a pty to 8 data bits without parity
whatever the host asks. [1] Client opens and closes of a pty are seen through
inotify on Linux; elsewhere a pty counts as always connected. While no
client has the pty open, output is discarded, as a real line would lose it.

Fault injection
---------------
:class:`Faults` acts on each :meth:`~Emulator.send` message: drop, corrupt
(one byte flipped), split into parts with gaps, truncate, delay; for the
next ``n`` messages or at random rates from a seeded generator.
:meth:`EmulatorServer.disconnect` unplugs the client (``hold=True`` keeps it
unplugged until :meth:`~EmulatorServer.reconnect`).
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import os
import random
import signal
import sys
import threading
import traceback
from collections.abc import Callable
from typing import IO, Any, ClassVar

import serial

from .._checks import check_number
from ._emulation_transports import (
    EmulatorServer,
    PtyServer,
    SerialSettings,
    TcpServer,
)
from ._pyserial._server import PyserialServer
from ._pyserial._server import live_emulators as _live_emulators

__all__ = [
    "Emulator",
    "EmulatorServer",
    "Faults",
    "SerialSettings",
    "emulator_class",
    "live_emulators",
    "serve_forever",
]

_HANDLER_PACKAGE = "handtool.devices._pyserial"
if _HANDLER_PACKAGE not in serial.protocol_handler_packages:
    serial.protocol_handler_packages.append(_HANDLER_PACKAGE)


class Faults:
    """Fault injection on an emulator's outgoing messages.

    Each :meth:`Emulator.send` call is one message. Queued faults (``*_next``)
    apply to the next messages in order, one fault per message; rates apply
    to every message at random, from a generator seeded with ``seed``.

    Parameters
    ----------
    seed : int or None, default=None
        Seed of the generator behind rates, corrupt bytes and split points.

    Attributes
    ----------
    drop_rate, corrupt_rate, split_rate, truncate_rate : float
        Probability per message, 0 by default. A random truncation keeps
        a random leading part of the message (at least one byte).
    latency : float
        Seconds added before every message, 0 by default.
    counts : dict of str to int
        How many of each fault were applied.

    Examples
    --------
    >>> f = Faults(seed=0)
    >>> f.drop_next()
    >>> f.apply(b"OKAYA896\\r"), f.apply(b"OKAYA896\\r")
    ([], [(0.0, b'OKAYA896\\r')])
    >>> f.split_next(parts=3, gap=0.01)
    >>> [chunk for _, chunk in f.apply(b"abcdef")]
    [b'ab', b'cd', b'ef']
    >>> f.counts["drop"], f.counts["split"]
    (1, 1)
    >>> f.truncate_rate = 1.0
    >>> [len(chunk) < 9 for _, chunk in f.apply(b"OKAYA896\\r")]
    [True]
    """

    def __init__(self, *, seed: int | None = None) -> None:
        self.rng = random.Random(seed)
        self.drop_rate = 0.0
        self.corrupt_rate = 0.0
        self.split_rate = 0.0
        self.truncate_rate = 0.0
        self.latency = 0.0
        self.counts = {"drop": 0, "corrupt": 0, "split": 0, "truncate": 0, "delay": 0}
        self._queue: list[tuple[str, dict[str, Any]]] = []
        self._lock = threading.Lock()

    def pass_next(self, n: int = 1) -> None:
        """Let the next ``n`` messages through untouched.

        This aims a queued fault at a later message: ``pass_next(4);
        drop_next()`` drops the fifth.
        """
        self._push("", n)

    def drop_next(self, n: int = 1) -> None:
        """Drop the next ``n`` messages (the host sees a timeout)."""
        self._push("drop", n)

    def corrupt_next(self, n: int = 1) -> None:
        """Flip one random byte of each of the next ``n`` messages."""
        self._push("corrupt", n)

    def split_next(self, n: int = 1, *, parts: int = 2, gap: float = 0.002) -> None:
        """Deliver each of the next ``n`` messages in pieces.

        Each goes in ``parts`` pieces, ``gap`` seconds apart.
        """
        check_number("parts", parts, low=1, inclusive=True, integer=True)
        self._push("split", n, parts=parts, gap=gap)

    def truncate_next(self, n: int = 1, *, keep: float = 0.5) -> None:
        """Send only the first ``keep`` fraction of each of the next ``n``."""
        check_number("keep", keep, high=1, inclusive=True, high_inclusive=False)
        self._push("truncate", n, keep=keep)

    def delay_next(self, seconds: float, n: int = 1) -> None:
        """Hold each of the next ``n`` messages back ``seconds`` seconds."""
        self._push("delay", n, seconds=seconds)

    def clear(self) -> None:
        """Forget queued faults and set every rate and the latency to 0."""
        with self._lock:
            self._queue.clear()
            self.drop_rate = self.corrupt_rate = self.split_rate = 0.0
            self.truncate_rate = self.latency = 0.0

    @property
    def pending(self) -> int:
        """Number of queued faults not yet applied."""
        return len(self._queue)

    def _push(self, kind: str, n: int, **opts: Any) -> None:
        with self._lock:
            self._queue.extend((kind, opts) for _ in range(n))

    def apply(self, data: bytes) -> list[tuple[float, bytes]]:
        """The ``(delay_s, chunk)`` pieces to write for one message."""
        with self._lock:
            queued = bool(self._queue)
            kind, opts = self._queue.pop(0) if queued else ("", {})
            rng = self.rng
            if not kind and not queued:
                for name in ("drop", "corrupt", "split", "truncate"):
                    rate = getattr(self, f"{name}_rate")
                    if rate and rng.random() < rate:
                        kind = name
                        break
            delay = self.latency
            if kind:
                self.counts[kind] += 1
            if kind == "drop":
                return []
            if kind == "delay":
                delay += opts["seconds"]
            elif kind == "corrupt" and data:
                buf = bytearray(data)
                buf[rng.randrange(len(buf))] ^= rng.randrange(1, 256)
                data = bytes(buf)
            elif kind == "truncate":
                # at random: cut anywhere, keeping at least one byte
                keep = opts["keep"] if opts else rng.random()
                data = data[: max(int(len(data) * keep), 0 if opts else 1)]
            elif kind == "split" and len(data) > 1:
                if opts:  # queued: even pieces
                    parts = min(opts["parts"], len(data))
                    cuts = [round(len(data) * i / parts) for i in range(1, parts)]
                else:  # at random: two pieces, cut anywhere
                    cuts = [rng.randrange(1, len(data))]
                gap = opts.get("gap", 0.002)
                bounds = [0, *cuts, len(data)]
                return [
                    (delay + i * gap, data[a:b])
                    for i, (a, b) in enumerate(itertools.pairwise(bounds))
                ]
            return [(delay, data)]


class Emulator:
    """Base class of device emulators (see the module docstring).

    Parameters
    ----------
    seed : int or None, default=None
        Seed of :attr:`faults`.

    Attributes
    ----------
    faults : Faults
        Fault injection on outgoing messages.
    lock : threading.RLock
        Held while any hook runs.
    settings : SerialSettings or None
        The host's line settings last seen, ``None`` where not observable.
    counters : dict of str to int
        ``bytes_in``, ``bytes_out``, ``messages``, ``connects``,
        ``disconnects``, ``breaks``, ``discarded`` (bytes lost because no
        client read them) and ``errors`` (exceptions raised by hooks).
    """

    #: Short name, used for pyserial URL names and messages.
    name: ClassVar[str] = "emulator"
    #: Seconds between :meth:`on_tick` calls; ``None`` for no ticks.
    tick_interval: float | None = None

    def __init__(self, *, seed: int | None = None) -> None:
        self.faults = Faults(seed=seed)
        self.lock = threading.RLock()
        self.settings: SerialSettings | None = None
        self.counters = dict.fromkeys(
            ("bytes_in", "bytes_out", "messages", "connects", "disconnects"), 0
        ) | {"breaks": 0, "discarded": 0, "errors": 0}
        self.server: EmulatorServer | None = None

    # ------------------------------------------------------------- hooks
    def on_bytes(self, data: bytes) -> None:
        """Handle bytes that arrived from the host (in any chunking)."""
        raise NotImplementedError(f"{type(self).__name__} must define on_bytes()")

    def on_tick(self, now_ns: int) -> None:
        """Called every :attr:`tick_interval` s with ``time.monotonic_ns()``."""

    def on_connect(self) -> None:
        """A client connected (opened the pty, connected over TCP...)."""

    def on_disconnect(self) -> None:
        """The client went away, or the server unplugged it."""

    def on_settings(
        self, settings: SerialSettings, previous: SerialSettings | None
    ) -> None:
        """The host changed its line settings (pty and pyserial only)."""

    def on_break(self, duration: float) -> None:
        """The host sent a serial break of ``duration`` s (pyserial only)."""

    # ------------------------------------------------------------ output
    def send(self, data: bytes) -> None:
        """Send one message to the host, through :attr:`faults`."""
        self.counters["messages"] += 1
        server = self.server
        if server is not None:
            for delay, chunk in self.faults.apply(bytes(data)):
                server.write(chunk, delay)

    def send_raw(self, data: bytes, delay: float = 0.0) -> None:
        """Send bytes as they are, after ``delay`` seconds, without faults."""
        server = self.server
        if server is not None:
            server.write(bytes(data), delay)

    # ----------------------------------------------------------- serving
    def serve_pty(
        self, *, link: str | os.PathLike[str] | None = None
    ) -> EmulatorServer:
        """Serve on a new pseudo-terminal; see the module docstring."""
        return PtyServer(self, link=link).start()

    def serve_tcp(self, port: int = 0, *, host: str = "127.0.0.1") -> EmulatorServer:
        """Serve on a TCP port (0 picks a free one)."""
        return TcpServer(self, host=host, port=port).start()

    def serve_pyserial(self, name: str | None = None) -> EmulatorServer:
        """Serve in process as the pyserial URL ``handtool://<name>``."""
        return PyserialServer(self, name=name).start()

    def serve(self, transport: str, **options: Any) -> EmulatorServer:
        """Serve on ``"pty"``, ``"tcp"`` or ``"pyserial"`` with its options."""
        methods: dict[str, Callable[..., EmulatorServer]] = {
            "pty": self.serve_pty,
            "tcp": self.serve_tcp,
            "pyserial": self.serve_pyserial,
        }
        try:
            method = methods[transport]
        except KeyError:
            raise ValueError(
                f"transport must be 'pty', 'tcp' or 'pyserial', got {transport!r}."
            ) from None
        return method(**options)

    def disconnect(self, *, hold: bool = False) -> None:
        """Unplug the current client; see :meth:`EmulatorServer.disconnect`."""
        if self.server is not None:
            self.server.disconnect(hold=hold)

    def reconnect(self) -> None:
        """Let clients connect again after ``disconnect(hold=True)``."""
        if self.server is not None:
            self.server.reconnect()

    def _call(self, hook: Callable[..., None], *args: Any) -> None:
        """Run a hook under the lock; an exception is printed and counted."""
        with self.lock:
            try:
                hook(*args)
            except Exception:
                self.counters["errors"] += 1
                traceback.print_exc(file=sys.stderr)


def live_emulators() -> dict[str, str]:
    """Names of in-process emulators served as ``handtool://<name>``.

    Returns
    -------
    dict of str to str
        Name -> emulator class name.
    """
    return _live_emulators()


def emulator_class(plugin: str) -> type[Emulator]:
    """The emulator class of a device plugin (its ``Device.emulator``).

    Parameters
    ----------
    plugin : str
        Registry name, e.g. ``"polaris"``.

    Raises
    ------
    ValueError
        If the plugin is unknown or ships no emulator.

    Examples
    --------
    >>> emulator_class("polaris").__name__
    'PolarisEmulator'
    >>> emulator_class("imu-board").__name__
    'BoardEmulator'
    """
    import importlib

    from ._registry import resolve

    target = getattr(resolve(plugin), "emulator", None)
    if not target:
        raise ValueError(f"device plugin {plugin!r} ships no emulator.")
    if isinstance(target, str):
        module, _, name = target.partition(":")
        target = getattr(importlib.import_module(module), name)
    if not (isinstance(target, type) and issubclass(target, Emulator)):
        raise TypeError(
            f"{plugin!r} names {target!r} as its emulator, which is not an Emulator."
        )
    return target


def add_transport_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--pty`` / ``--tcp PORT`` / ``--host`` / ``--link`` to an emulator's command line.

    :func:`transport_options` turns the parsed arguments back into the
    ``(transport, options)`` that :func:`serve_forever` takes.

    Examples
    --------
    >>> import argparse
    >>> parser = argparse.ArgumentParser()
    >>> add_transport_arguments(parser)
    >>> transport_options(parser.parse_args(["--tcp", "8765"]))
    ('tcp', {'port': 8765, 'host': '127.0.0.1'})
    """
    where = parser.add_mutually_exclusive_group()
    where.add_argument(
        "--pty", action="store_true", help="serve on a new pseudo-terminal (default)"
    )
    where.add_argument(
        "--tcp", type=int, metavar="PORT", help="serve on a TCP port (0: any free one)"
    )
    parser.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to bind with --tcp (default 127.0.0.1)",
    )
    parser.add_argument("--link", help="with --pty: also make a symlink at this path")


def transport_options(args: argparse.Namespace) -> tuple[str, dict[str, Any]]:
    """``(transport, options)`` for :func:`serve_forever` from :func:`add_transport_arguments`'s."""
    if args.tcp is not None:
        return "tcp", {"port": args.tcp, "host": args.host}
    return "pty", {"link": args.link}


def serve_forever(
    emulator: Emulator,
    transport: str = "pty",
    *,
    file: IO[str] | None = None,
    stop: threading.Event | None = None,
    **options: Any,
) -> int:
    """Serve until interrupted; print the address first. For ``handtool emulate``.

    Parameters
    ----------
    emulator : Emulator
    transport : {"pty", "tcp", "pyserial"}, default="pty"
    file : text stream, default=sys.stdout
        Where the address is printed, as the first line, flushed.
    stop : threading.Event, optional
        Set it to stop serving (SIGINT and SIGTERM also stop it).
    **options
        Passed on: ``link`` (pty), ``port`` and ``host`` (tcp), ``name``.

    Returns
    -------
    int
        0, the exit status for a CLI.
    """
    stop = stop or threading.Event()
    file = sys.stdout if file is None else file
    previous = {}
    if threading.current_thread() is threading.main_thread():
        # SIGINT too: a shell starts a background job with SIGINT ignored, so
        # Python would raise no KeyboardInterrupt for `kill -INT` of one
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, lambda *_: stop.set())
    try:
        with (
            contextlib.suppress(KeyboardInterrupt),
            emulator.serve(transport, **options) as address,
        ):
            print(address, file=file, flush=True)
            while not stop.wait(0.2):
                pass
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0
