"""One device's reader thread of a recording: frames in, queue items out."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from ..devices import Device, Frame
from ..exceptions import DeviceError, ProtocolError

__all__ = ["DeviceReader"]

#: Longest time spent at stop() taking the frames a device still holds.
_FINAL_DRAIN_S = 0.5


class DeviceReader:
    """Read one device until stopped, riding out its errors and reconnecting.

    Every sample becomes a queue item ``("s", name, stream, host_ns,
    counter, fields)``, every corrupt record the device keeps ``("c", name,
    record)``, every event ``("l", name, host_ns, level, text)``; the
    :class:`~handtool.recording.Recorder`'s writer thread writes them.

    Parameters
    ----------
    name : str
        The device's name in the file.
    device : Device
    put : callable
        Queues one item; returns False when the item was dropped.
    stop : threading.Event
        Set when the recording stops.
    reconnect : bool
        Reconnect (with back-off) after a failure, instead of stopping.
    max_transient_errors : int
        Device-reported errors in a row that are ridden out (see
        :class:`~handtool.recording.Recorder`).
    """

    def __init__(
        self,
        name: str,
        device: Device,
        *,
        put: Callable[[tuple[Any, ...]], bool],
        stop: threading.Event,
        reconnect: bool,
        max_transient_errors: int,
    ) -> None:
        self.name = name
        self.device = device
        self._put = put
        self._stop = stop
        self.reconnect = reconnect
        self.max_transient_errors = max_transient_errors
        #: Samples queued per stream.
        self.counts: dict[str, int] = {}
        #: Device errors ridden out.
        self.transient_errors = 0
        # The device's stats.corrupt when its corrupt records were last
        # queued: what it rejected before (while it opened) belongs to this
        # session too, so the caller makes the reader before opening it.
        self._seen_corrupt = device.stats.corrupt
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        """Start the reader thread."""
        self._thread = threading.Thread(
            target=self._loop, name=f"handtool-recorder-{self.name}", daemon=True
        )
        self._thread.start()

    def join(self) -> None:
        """Wait for the thread, which ends soon after ``stop`` is set."""
        if self._thread is not None:
            self._thread.join()

    def corrupt_items(self) -> list[tuple[Any, ...]]:
        """Queue items for the corrupt records not queued yet."""
        dev, name = self.device, self.name
        total = dev.stats.corrupt
        new = total - self._seen_corrupt
        if new <= 0:
            return []
        self._seen_corrupt = total
        log = dev.corrupt_log
        have = min(new, len(log))
        items: list[tuple[Any, ...]] = []
        if have < new:
            items.append(
                (
                    "l",
                    name,
                    time.monotonic_ns(),
                    4,
                    f"{new - have} corrupt records fell out of the in-memory log "
                    "before they could be written",
                )
            )
        items += [("c", name, rec) for rec in list(log)[len(log) - have :]]
        return items

    def _drain_corrupt(self) -> None:
        for item in self.corrupt_items():
            self._put(item)

    def _log(self, level: int, text: str, host_ns: int | None = None) -> None:
        now = time.monotonic_ns() if host_ns is None else host_ns
        self._put(("l", self.name, now, level, text))

    def _record_frame(self, frame: Frame) -> None:
        try:
            records = frame.stream_records()
        except Exception as err:
            self._log(
                4,
                f"frame {frame!r:.200} has no stream_records(): {err!r}",
                frame.host_ns,
            )
            return
        counts = self.counts
        host_ns = frame.host_ns
        for stream, (counter, fields) in records.items():
            if self._put(("s", self.name, stream, host_ns, counter, fields)):
                counts[stream] = counts.get(stream, 0) + 1

    def _is_transient(self, err: BaseException, in_a_row: int) -> bool:
        """A device error to log and ride out (the device answered with it)."""
        return (
            isinstance(err, ProtocolError)
            and err.code is not None
            and in_a_row < self.max_transient_errors
        )

    def _loop(self) -> None:
        dev = self.device
        backoff = 0.25
        in_a_row = 0  # device-reported errors since the last good read
        while not self._stop.is_set():
            try:
                frame = dev.read(timeout=0.1)
                backoff = 0.25
                in_a_row = 0
            except (DeviceError, OSError) as err:
                self._drain_corrupt()
                if self._is_transient(err, in_a_row):
                    in_a_row += 1
                    self.transient_errors += 1
                    code = getattr(err, "code", None)
                    self._log(
                        3,
                        f"device reported error {code} ({in_a_row} in a row; "
                        f"polling goes on): {err}",
                    )
                    continue
                in_a_row = 0
                self._log(4, f"device error: {err}")
                if not self.reconnect or self._stop.wait(backoff):
                    break
                backoff = min(backoff * 2, 5.0)
                try:
                    before = dev.stats.outage_s
                    dev.reconnect()
                    gap = dev.stats.outage_s - before
                    self._log(
                        2,
                        f"reconnected after {gap:.3f} s without the device (its "
                        "streams have a gap there: nothing is recorded for it)",
                    )
                except (DeviceError, OSError) as err2:
                    self._log(4, f"reconnect failed: {err2}")
                continue
            except Exception as err:  # a driver bug must not kill the session
                self._log(5, f"driver raised {err!r}")
                if self._stop.wait(0.1):
                    break
                continue
            if frame is not None:
                self._record_frame(frame)
            if dev.stats.corrupt != self._seen_corrupt:
                self._drain_corrupt()
        self._final_drain()
        self._drain_corrupt()

    def _final_drain(self) -> None:
        """Record the frames the device already holds when the recording stops."""
        dev = self.device
        deadline = time.monotonic() + _FINAL_DRAIN_S
        while dev.is_open and time.monotonic() < deadline:
            try:
                frame = dev.read_nowait()
            except Exception:  # logged by the loop already; the recording stops
                return
            if frame is None:
                return
            self._record_frame(frame)
