"""The interface every device plugin implements."""

from __future__ import annotations

import abc
import contextlib
import logging
import threading
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, ClassVar, Self

from ..exceptions import DeviceError, ProtocolError
from ._url import DeviceURL, parse_device_url

__all__ = ["CorruptRecord", "Device", "DeviceInfo", "DeviceStats", "Frame"]

_log = logging.getLogger("handtool.devices")
_log.addHandler(logging.NullHandler())  # a library logs; the application shows


@dataclass(frozen=True, slots=True)
class Frame:
    """Base of every device frame.

    Parameters
    ----------
    host_ns : int
        Host ``time.monotonic_ns()`` when the frame's last byte was read.
    counter : int
        The device's own counter for the frame (sequence or frame number).
    """

    host_ns: int
    counter: int

    def stream_records(self) -> dict[str, tuple[int, dict[str, Any]]]:
        """The frame's samples, per stream, for recording.

        Returns a mapping of stream name (``"imu"``, ``"hx711"``,
        ``"polaris"``...) to ``(device_counter, {field: value})`` with the
        field names of :mod:`handtool.timeseries`. A frame may carry samples
        of several streams (the glove board's frame holds the IMU sample and,
        when a new one arrived, the HX711 sample with its own counter).
        """
        raise NotImplementedError(
            f"{type(self).__name__} does not define stream_records()"
        )


@dataclass(frozen=True, slots=True)
class CorruptRecord:
    """A piece of input that did not parse, kept for the session log.

    Parameters
    ----------
    host_ns : int
        Host ``time.monotonic_ns()`` when it was read.
    raw : bytes
        The bytes, as received.
    reason : str
        Why it was rejected.
    """

    host_ns: int
    raw: bytes
    reason: str


@dataclass(slots=True)
class DeviceStats:
    """Counters a driver keeps while open; each says what it measures.

    Attributes
    ----------
    received : int
        Frames delivered to the caller.
    corrupt : int
        Pieces of input that failed to parse (each also in the corrupt log):
        bad checksums, truncated or garbled replies and lines, junk.
    text : int
        Lines of plain text that are not data and not corrupt (a board's
        boot banner, firmware messages).
    partial : int
        Frames delivered with part of their content unusable (a board line
        with a sensor entry absent or malformed: that sensor not valid).
    dropped : int
        Frames known lost: gaps in the device's counter, or frames discarded
        because the caller did not keep up.
    duplicates : int
        Frames the device sent again with a counter it had already sent
        (not the driver's own early polls: see the driver's counters).
    timeouts : int
        Requests the device did not answer in time (polled devices).
    device_errors : int
        Error replies the device sent and the driver rode out.
    reconnects : int
        Successful reconnections after a lost connection.
    outages : int
        Lost connections that ended in a reconnection.
    outage_s : float
        Seconds from losing the connection to being connected again, summed
        over :attr:`outages`.
    """

    received: int = 0
    corrupt: int = 0
    text: int = 0
    partial: int = 0
    dropped: int = 0
    duplicates: int = 0
    timeouts: int = 0
    device_errors: int = 0
    reconnects: int = 0
    outages: int = 0
    outage_s: float = 0.0

    def as_dict(self) -> dict[str, int | float]:
        """The counters as a plain dict."""
        return {name: getattr(self, name) for name in self.__slots__}


@dataclass(frozen=True)
class DeviceInfo:
    """What a device says about itself once open.

    Parameters
    ----------
    plugin : str
        Registry name, e.g. ``"polaris"``.
    url : str
        The URL it was opened with.
    firmware : str, default=""
        Firmware or protocol version as reported by the device.
    config : dict, default={}
        Rates, baud, tools, sensor names... everything worth recording.
    """

    plugin: str
    url: str
    firmware: str = ""
    config: dict[str, Any] = field(default_factory=dict)


class Device(abc.ABC):
    """Base class of device drivers.

    A driver's constructor only stores its settings; :meth:`open` connects.
    Use it as a context manager, iterate over it for frames, or poll
    :meth:`read_nowait` from a control loop.

    Subclasses set :attr:`plugin` and implement :meth:`_connect`,
    :meth:`_disconnect` and :meth:`_read_frame`.

    A device is read from one thread, but :meth:`close` may come from
    another one (a stop button, a signal handler): iterating then ends, it
    does not raise. A driver gets this by making :meth:`_read_frame` return
    ``None`` once ``self._is_open`` is False (:meth:`close` clears it before
    it calls :meth:`_disconnect`), and by not pulling the port from under a
    read in progress (the bundled drivers hold a lock in both).

    Parameters
    ----------
    url : str or DeviceURL
        Where the device is, e.g. ``"imu-board:///dev/ttyACM0?baud=230400"``.
        Query options become keyword options; explicit keyword options win.
    **options
        Driver options.
    """

    plugin: ClassVar[str] = ""
    #: ``"module:Class"`` of the plugin's wire-level emulator (an
    #: :class:`~handtool.devices.Emulator`), or ``None``; used by
    #: ``handtool emulate <plugin>``.
    emulator: ClassVar[str | None] = None
    #: How many corrupt records are kept in memory (the count is exact).
    corrupt_log_size: ClassVar[int] = 10_000
    #: Seconds iteration keeps trying to reconnect after a lost connection
    #: (a cable pulled and plugged back) before it gives up and raises.
    recover_within: float = 30.0

    def __init__(self, url: str | DeviceURL, **options: Any) -> None:
        self.url = url if isinstance(url, DeviceURL) else parse_device_url(url)
        self.options = {**self.url.options, **options}
        self.stats = DeviceStats()
        self.corrupt_log: deque[CorruptRecord] = deque(maxlen=self.corrupt_log_size)
        self._is_open = False
        self._down_since: float | None = None  # when the connection was lost
        self._closed = threading.Event()  # set by close(): ends waits

    # ----------------------------------------------------------------- life
    @property
    def is_open(self) -> bool:
        """Whether :meth:`open` succeeded and :meth:`close` was not called."""
        return self._is_open

    def open(self) -> Self:
        """Connect to the device and prepare it to stream. Returns ``self``."""
        if not self._is_open:
            self._closed.clear()
            self._connect()
            self._is_open = True
        return self

    def close(self) -> None:
        """Stop streaming and release the port. Safe to call twice."""
        self._closed.set()
        if self._is_open:
            self._is_open = False
            self._disconnect()

    def reconnect(self, *, timeout: float = 0.0) -> None:
        """Close and reopen the connection, keeping counters and logs.

        Parameters
        ----------
        timeout : float, default=0.0
            Keep trying this many seconds, with a back-off from 0.1 s to 1 s
            between tries (a port that vanished while its cable was out
            comes back when it is plugged in again); 0 tries once.
            :meth:`close` from another thread ends the tries.

        Raises
        ------
        DeviceError
            The last try's error, when none succeeded in time.

        Notes
        -----
        The time from losing the connection to being connected again is
        added to ``stats.outage_s`` (and ``stats.outages`` counts one);
        nothing is invented for the gap.
        """
        self._note_down()
        deadline = time.monotonic() + timeout
        backoff = 0.1
        self._closed.clear()
        while True:
            with contextlib.suppress(OSError, DeviceError):
                self._disconnect()
            self._is_open = False
            try:
                self._connect()
            except (OSError, DeviceError) as err:
                left = deadline - time.monotonic()
                if left <= 0 or self._closed.wait(min(backoff, left)):
                    if isinstance(err, DeviceError):
                        raise
                    raise DeviceError(
                        f"could not reconnect to {self.url.raw!r}: {err}"
                    ) from err
                backoff = min(backoff * 1.5, 1.0)
                continue
            break
        if self._closed.is_set():  # close() came from another thread meanwhile
            with contextlib.suppress(OSError, DeviceError):
                self._disconnect()
            return
        self._is_open = True
        self.stats.reconnects += 1
        down, self._down_since = self._down_since, None
        if down is not None:
            self.stats.outages += 1
            self.stats.outage_s += time.monotonic() - down

    def _note_down(self) -> None:
        """Drivers call this when they find the connection lost."""
        if self._down_since is None:
            self._down_since = time.monotonic()

    def __enter__(self) -> Self:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:  # pragma: no cover - best effort at exit
        with contextlib.suppress(Exception):
            self.close()

    # --------------------------------------------------------------- frames
    def read(self, timeout: float | None = 1.0) -> Frame | None:
        """Block up to ``timeout`` seconds for the next frame.

        Returns ``None`` when no frame arrived in time.
        """
        self._require_open()
        return self._read_frame(timeout)

    def read_nowait(self) -> Frame | None:
        """Return a frame if one is already available, else ``None``."""
        self._require_open()
        return self._read_frame(0.0)

    def __iter__(self) -> Iterator[Frame]:
        """Frames until the device is closed.

        Iteration rides out what a device recovers from: an error the
        device itself reports (a :class:`~handtool.exceptions.ProtocolError`
        with a ``code``, which the driver counts in ``stats.device_errors``)
        is logged on the ``handtool.devices`` logger, and reading goes on; a lost
        connection is reconnected with back-off for up to
        :attr:`recover_within` seconds (``stats.outages``). It ends when
        the device is closed, and raises only what it cannot recover from.
        """
        while self._is_open:
            try:
                frame = self._read_frame(0.5)
            except ProtocolError as err:
                if err.code is None or not self._is_open:
                    raise
                _log.warning("%s: %s (reading goes on)", self.url.raw, err)
                continue
            except DeviceError as err:
                if not self._is_open:
                    return
                _log.warning("%s: %s; reconnecting", self.url.raw, err)
                try:
                    self.reconnect(timeout=self.recover_within)
                except DeviceError:
                    if self._closed.is_set():
                        return
                    raise
                _log.warning("%s: reconnected", self.url.raw)
                continue
            if frame is not None:
                yield frame

    @abc.abstractmethod
    def info(self) -> DeviceInfo:
        """Firmware, version and configuration of the open device."""

    # ---------------------------------------------------- for subclasses
    @abc.abstractmethod
    def _connect(self) -> None:
        """Open the transport and bring the device into streaming state."""

    @abc.abstractmethod
    def _disconnect(self) -> None:
        """Stop the device and close the transport."""

    @abc.abstractmethod
    def _read_frame(self, timeout: float | None) -> Frame | None:
        """Return the next frame within ``timeout`` seconds, or ``None``."""

    def _record_corrupt(self, raw: bytes, reason: str) -> None:
        """Count and keep a piece of input that failed to parse."""
        self.stats.corrupt += 1
        self.corrupt_log.append(CorruptRecord(time.monotonic_ns(), bytes(raw), reason))

    def _require_open(self) -> None:
        if not self._is_open:
            raise DeviceError(
                f"{self.plugin or type(self).__name__} device {self.url.raw!r} is "
                "not open; call open() or use it in a with-block first."
            )

    def __repr__(self) -> str:
        state = "open" if self._is_open else "closed"
        return f"<{type(self).__name__} {self.url.raw!r} {state}>"
