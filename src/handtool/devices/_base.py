"""The interface every device plugin implements."""

from __future__ import annotations

import abc
import contextlib
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, ClassVar, Self

from ..exceptions import DeviceError
from ._url import DeviceURL, parse_device_url

__all__ = ["CorruptRecord", "Device", "DeviceInfo", "DeviceStats", "Frame"]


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
    """Counters a driver keeps while open.

    Attributes
    ----------
    received : int
        Frames delivered to the caller.
    corrupt : int
        Pieces of input that failed to parse (each also in the corrupt log).
    dropped : int
        Frames known lost: gaps in the device's counter, or frames discarded
        because the caller did not keep up.
    duplicates : int
        Frames discarded because their counter repeated an earlier one.
    reconnects : int
        Successful reconnections after a lost connection.
    """

    received: int = 0
    corrupt: int = 0
    dropped: int = 0
    duplicates: int = 0
    reconnects: int = 0

    def as_dict(self) -> dict[str, int]:
        """The counters as a plain dict."""
        return {
            "received": self.received,
            "corrupt": self.corrupt,
            "dropped": self.dropped,
            "duplicates": self.duplicates,
            "reconnects": self.reconnects,
        }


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
    #: :class:`~handtool.devices._emulation.Emulator`), or ``None``; used by
    #: ``handtool emulate <plugin>``.
    emulator: ClassVar[str | None] = None
    #: How many corrupt records are kept in memory (the count is exact).
    corrupt_log_size: ClassVar[int] = 10_000

    def __init__(self, url: str | DeviceURL, **options: Any) -> None:
        self.url = url if isinstance(url, DeviceURL) else parse_device_url(url)
        self.options = {**self.url.options, **options}
        self.stats = DeviceStats()
        self.corrupt_log: deque[CorruptRecord] = deque(maxlen=self.corrupt_log_size)
        self._is_open = False

    # ----------------------------------------------------------------- life
    @property
    def is_open(self) -> bool:
        """Whether :meth:`open` succeeded and :meth:`close` was not called."""
        return self._is_open

    def open(self) -> Self:
        """Connect to the device and prepare it to stream. Returns ``self``."""
        if not self._is_open:
            self._connect()
            self._is_open = True
        return self

    def close(self) -> None:
        """Stop streaming and release the port. Safe to call twice."""
        if self._is_open:
            self._is_open = False
            self._disconnect()

    def reconnect(self) -> None:
        """Close and reopen the connection, keeping counters and logs."""
        with contextlib.suppress(OSError, DeviceError):
            self._disconnect()
        self._is_open = False
        self._connect()
        self._is_open = True
        self.stats.reconnects += 1

    def __enter__(self) -> Self:
        return self.open()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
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
        """Frames until the device is closed."""
        while self._is_open:
            frame = self._read_frame(0.5)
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
