"""The recorder: one reader thread per device, one writer thread, one file."""

from __future__ import annotations

import contextlib
import queue
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Self

from .._checks import check_number
from ..devices import Device
from ..exceptions import RecordingError
from ..hand import HandModel
from ._device_reader import DeviceReader
from ._foxglove import mounts_from_static_pose
from ._status import (
    RecorderStatus,
    StreamStatus,
    session_end_metadata,
    write_start_metadata,
)
from ._views import jaw_calibration_of
from ._writer import DEFAULT_MIN_FREE_BYTES, SessionWriter

__all__ = ["Recorder"]

_STOP = object()


class Recorder:
    """Record devices to a crash-safe MCAP session file.

    Each device gets a reader thread that stamps every sample with the host
    ``monotonic_ns`` at receipt (the driver's frame time) next to the
    device's own counter; one writer thread encodes and writes them, and
    flushes the file every ``flush_interval`` seconds, so a killed recording
    loses at most about that much. Read the file back with
    :func:`~handtool.recording.read_session`.

    Parameters
    ----------
    devices : Device, sequence of Device, or mapping of str to Device
        What to record; a mapping's keys name the devices in the file,
        otherwise each is named by its plugin (``"imu-board"``,
        ``"polaris"``). Devices that are not open are opened by
        :meth:`start` and closed by :meth:`stop`.
    path : str or Path
        The ``.mcap`` file to create.
    notes : str, default=""
        Operator's notes, stored in the session metadata.
    metadata : mapping, optional
        Anything else to store (surgeon id, task...), as metadata
        ``handtool.user``.
    hand_model : HandModel, optional
        The glove's model, stored as an attachment and used for the skeleton
        view; the default model when omitted.
    calibrations : mapping of str to object, optional
        Calibrations (jaw, static pose...) to store, each as JSON: plain data,
        or an object with ``to_dict()`` or ``to_json()``.
    overwrite : bool, default=False
    flush_interval : float, default=0.5
        Seconds between flushes (see :class:`SessionWriter`).
    fsync : bool, default=True
    compression : {"zstd", "lz4", "none"}, default="zstd"
    float_precision : {"float32", "float64"}, default="float32"
        How float fields are stored (see :class:`SessionWriter`): 32-bit
        floats resolve a thousand times finer than the BNO055's quaternion
        unit and than the Polaris; ``"float64"`` keeps every bit.
    min_free_bytes : int, default=200 MiB
        Refuse to start with less free disk space than this.
    foxglove : bool, default=True
        Compute the Foxglove views: the glove skeleton (``/glove/tf``,
        ``/glove/bones``), each IMU's status (``/glove/imus``), each tool's
        pose (``/polaris/<tool>/pose``) and, with a jaw calibration, the jaw
        angle (``/jaw``). They go to a live view, and into the file only at
        ``view_rate``; ``handtool view`` recomputes them from the streams.
    skeleton_rate : float, default=30.0
    view_rate : float, default=0.0
        Most messages per second of each Foxglove view in the file (0:
        none); a live view gets them all (see :class:`SessionWriter`).
    segment_offsets_mm, mounts, glove_origin_mm, wrist_tool : optional
        Skeleton geometry, see :mod:`handtool.recording._foxglove`. Without
        ``mounts``, a ``"static_pose"`` calibration (a
        :class:`~handtool.calibration.StaticPose`) sets them so that the
        skeleton is a straight hand in the static pose.
    reconnect : bool, default=True
        When a device fails mid-session, log it and keep trying to
        reconnect (with back-off) until stopped. The time without it is a
        gap in its streams (no sample is invented for it), logged, and in
        the device's ``outages`` and ``outage_s`` in the status and the
        session's end record.
    max_transient_errors : int, default=5
        An error the device itself reports (a
        :class:`~handtool.exceptions.ProtocolError` with a ``code``, such as
        the Polaris answering a poll with ``ERRORF1``) shows the device is
        there: it is logged and counted (``transient_errors`` in the status's
        ``devices``) and polling goes on. Only this many in a row count as a
        failure (a reconnect, when ``reconnect``); a lost connection always
        does.
    max_backlog : int, default=1_000_000
        Samples queued for the writer beyond which new ones are dropped and
        counted (only if the disk stalls for minutes).
    live : LiveView, optional
        A started :class:`~handtool.recording.LiveView`: what is written is
        also published there, for Foxglove to show as it happens.
    status_interval : float, default=1.0
        Seconds between ``/stats`` messages (each device's rates, drops and
        corrupt input).

    Examples
    --------
    A recording is started and stopped around a block::

        with Recorder([board, polaris], "session.mcap", notes="suturing") as rec:
            while surgeon_is_working():
                print(rec.status(), end="\\r")
                time.sleep(1)

    >>> Recorder([], "x.mcap")
    Traceback (most recent call last):
    ...
    ValueError: devices=[] is empty; give at least one Device to record.
    """

    def __init__(
        self,
        devices: Device | Sequence[Device] | Mapping[str, Device],
        path: str | Path,
        *,
        notes: str = "",
        metadata: Mapping[str, Any] | None = None,
        hand_model: HandModel | None = None,
        calibrations: Mapping[str, Any] | None = None,
        overwrite: bool = False,
        flush_interval: float = 0.5,
        fsync: bool = True,
        compression: str = "zstd",
        float_precision: str = "float32",
        min_free_bytes: int = DEFAULT_MIN_FREE_BYTES,
        foxglove: bool = True,
        skeleton_rate: float = 30.0,
        view_rate: float = 0.0,
        segment_offsets_mm: Mapping[str, Sequence[float]] | None = None,
        mounts: Any = None,
        glove_origin_mm: Sequence[float] | None = None,
        wrist_tool: str = "wrist",
        reconnect: bool = True,
        max_transient_errors: int = 5,
        max_backlog: int = 1_000_000,
        live: Any = None,
        status_interval: float = 1.0,
    ) -> None:
        self.devices = self._name_devices(devices)
        check_number(
            "max_transient_errors", max_transient_errors, inclusive=True, integer=True
        )
        self.max_transient_errors = max_transient_errors
        self.path = Path(path)
        self.notes = notes
        self.metadata = dict(metadata or {})
        self.calibrations = dict(calibrations or {})
        self.reconnect = reconnect
        self.max_backlog = int(max_backlog)
        if mounts is None and "static_pose" in self.calibrations:
            mounts = mounts_from_static_pose(
                self.calibrations["static_pose"], hand_model
            )
        self._writer = SessionWriter(
            self.path,
            overwrite=overwrite,
            flush_interval=flush_interval,
            fsync=fsync,
            compression=compression,
            float_precision=float_precision,
            min_free_bytes=min_free_bytes,
            foxglove=foxglove,
            hand_model=hand_model,
            skeleton_rate=skeleton_rate,
            view_rate=view_rate,
            segment_offsets_mm=segment_offsets_mm,
            mounts=mounts,
            glove_origin_mm=glove_origin_mm,
            wrist_tool=wrist_tool,
            jaw=jaw_calibration_of(self.calibrations.get("jaw")),
            live=live,
        )
        self.status_interval = float(status_interval)
        self.hand_model = self._writer.hand_model
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._readers: dict[str, DeviceReader] = {}
        self._writer_thread: threading.Thread | None = None
        self._opened: list[Device] = []
        self._dropped = 0
        self._error: BaseException | None = None
        self._t0_ns = 0
        self._t_stop_ns: int | None = None
        self._last: tuple[float, dict[tuple[str, str], int]] | None = None
        self._rates: dict[tuple[str, str], float] = {}
        self._started = False
        self._next_status_ns = 0
        self._final: RecorderStatus | None = None

    @staticmethod
    def _name_devices(devices: Any) -> dict[str, Device]:
        if isinstance(devices, Device):
            devices = [devices]
        if isinstance(devices, Mapping):
            named = {str(k): v for k, v in devices.items()}
        else:
            named = {}
            for d in devices:
                base = getattr(d, "plugin", "") or type(d).__name__.lower()
                name, n = base, 2
                while name in named:
                    name, n = f"{base}-{n}", n + 1
                named[name] = d
        if not named:
            raise ValueError(
                f"devices={devices!r} is empty; give at least one Device to record."
            )
        for name, d in named.items():
            if not isinstance(d, Device):
                raise TypeError(
                    f"devices[{name!r}] is a {type(d).__name__}, not a "
                    "handtool.devices.Device; open it with handtool.devices.open(url)."
                )
        return named

    # ----------------------------------------------------------- lifecycle
    @property
    def is_recording(self) -> bool:
        """Whether the recorder is running (started, not stopped or failed)."""
        return self._started and not self._stop.is_set()

    @property
    def error(self) -> BaseException | None:
        """The error that stopped the writer, if any."""
        return self._error

    def start(self) -> Self:
        """Create the file, open the devices, write the metadata, start the threads.

        Raises
        ------
        RecordingError
            The file cannot be created or written, or the disk is (nearly)
            full: at start, not after an hour.
        DeviceError
            A device cannot be opened (the file is deleted, the other devices
            the recorder opened are closed again).
        """
        if self._started:
            raise RecordingError(
                f"this recorder already ran ({str(self.path)!r}); make a new one."
            )
        self._writer.open()
        # Made before the devices open: what a device rejects while it opens
        # belongs to this session too.
        self._readers = {
            name: DeviceReader(
                name,
                dev,
                put=self._put,
                stop=self._stop,
                reconnect=self.reconnect,
                max_transient_errors=self.max_transient_errors,
            )
            for name, dev in self.devices.items()
        }
        try:
            for dev in self.devices.values():
                if not dev.is_open:
                    dev.open()
                    self._opened.append(dev)
            write_start_metadata(
                self._writer,
                notes=self.notes,
                user=self.metadata,
                calibrations=self.calibrations,
                devices=self.devices,
                session={"flush_interval_s": repr(self._writer.flush_interval)},
            )
            self._writer.flush()
        except BaseException:
            for dev in self._opened:
                with contextlib.suppress(Exception):  # the first error matters
                    dev.close()
            # nothing was recorded: leave no file behind to block the retry
            self._writer.discard()
            raise
        self._t0_ns = time.monotonic_ns()
        self._started = True
        self._writer_thread = threading.Thread(
            target=self._writer_loop, name="handtool-recorder-writer", daemon=True
        )
        self._writer_thread.start()
        for reader in self._readers.values():
            reader.start()
        return self

    def stop(self) -> RecorderStatus:
        """Stop the threads, write the end-of-session metadata, close the file.

        Returns the final status. Safe to call twice.

        Raises
        ------
        RecordingError
            If the writer failed during the session (e.g. the disk filled);
            the file holds everything up to the failure.
        """
        if not self._started:
            raise RecordingError("the recorder was never started; call start() first.")
        if self._final is not None:
            return self._final
        self._stop.set()
        for reader in self._readers.values():
            reader.join()
        self._t_stop_ns = time.monotonic_ns()
        self._queue.put(_STOP)
        if self._writer_thread is not None:
            self._writer_thread.join()
        for name, dev in self.devices.items():
            if dev not in self._opened:
                continue
            try:
                dev.close()
            except Exception as err:  # closing must not hide the recording
                self._write_now(
                    ("l", name, time.monotonic_ns(), 4, f"close failed: {err!r}")
                )
        # What the devices rejected while closing (a line cut by the close);
        # the writer thread is gone, so these are written from here.
        for reader in self._readers.values():
            for item in reader.corrupt_items():
                self._write_now(item)
        status = self.status()
        if self._error is None:
            try:
                self._write_end_metadata(status)
                self._writer.close()
            except RecordingError as err:
                self._error = err
        else:
            with contextlib.suppress(RecordingError):
                self._writer.close()
        status = self.status()
        self._final = status
        if self._error is not None:
            raise RecordingError(
                f"the recording {str(self.path)!r} failed: {self._error}; it holds "
                "what was written before the failure (read_session recovers it)."
            ) from self._error
        return status

    def _write_end_metadata(self, status: RecorderStatus) -> None:
        self._writer.write_metadata(
            "handtool.session_end", session_end_metadata(status, self._t_stop_ns)
        )

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, exc_type: type[BaseException] | None, *exc: object) -> None:
        if self._started and self._final is None:
            try:
                self.stop()
            except RecordingError:
                if exc_type is None:
                    raise

    def record(
        self,
        duration_s: float,
        *,
        on_status: Callable[[RecorderStatus], None] | None = None,
        interval: float = 1.0,
    ) -> RecorderStatus:
        """Start, record for ``duration_s`` seconds (or until Ctrl-C), stop.

        ``on_status`` is called with the status about every ``interval``
        seconds, e.g. ``lambda s: print(s, end="\\r")``.
        """
        if not self._started:
            self.start()
        end = time.monotonic() + float(duration_s)
        try:
            while self.is_recording and time.monotonic() < end:
                time.sleep(max(0.0, min(interval, end - time.monotonic())))
                if on_status is not None:
                    on_status(self.status())
        except KeyboardInterrupt:
            pass
        return self.stop()

    # --------------------------------------------------------------- status
    def status(self) -> RecorderStatus:
        """Report frames per stream, recent rates, drops, corrupt input, bytes written."""
        now = time.monotonic()
        counts = {
            (name, stream): n
            for name, reader in self._readers.items()
            for stream, n in list(reader.counts.items())
        }
        if self._last is None:
            dt = (time.monotonic_ns() - self._t0_ns) / 1e9 if self._started else 0.0
            if dt > 0:
                self._rates = {k: c / dt for k, c in counts.items()}
            self._last = (now, counts)
        elif now - self._last[0] >= 0.5:
            dt = now - self._last[0]
            self._rates = {
                k: (c - self._last[1].get(k, 0)) / dt for k, c in counts.items()
            }
            self._last = (now, counts)
        streams_by_name: dict[str, int] = {}
        for _, s in counts:
            streams_by_name[s] = streams_by_name.get(s, 0) + 1
        streams = {}
        for (dev, s), c in counts.items():
            key = s if streams_by_name[s] == 1 else f"{dev}/{s}"
            streams[key] = StreamStatus(count=c, rate_hz=self._rates.get((dev, s), 0.0))
        end_ns = self._t_stop_ns or time.monotonic_ns()
        return RecorderStatus(
            elapsed_s=(end_ns - self._t0_ns) / 1e9 if self._started else 0.0,
            running=self.is_recording,
            streams=streams,
            devices={
                name: {
                    **dev.stats.as_dict(),
                    "transient_errors": (
                        self._readers[name].transient_errors
                        if name in self._readers
                        else 0
                    ),
                }
                for name, dev in self.devices.items()
            },
            backlog=self._queue.qsize(),
            dropped=self._dropped,
            messages=self._writer.message_count,
            bytes_written=self._writer.bytes_written,
            error=None if self._error is None else str(self._error),
        )

    def status_line(self) -> str:
        """``str(self.status())``: the line the CLI prints."""
        return str(self.status())

    # -------------------------------------------------------------- threads
    def _put(self, item: tuple[Any, ...]) -> bool:
        if self._queue.qsize() >= self.max_backlog:
            self._dropped += 1
            return False
        self._queue.put(item)
        return True

    def _write_now(self, item: tuple[Any, ...]) -> None:
        """Write one queue item from this thread (the writer thread is done)."""
        if self._error is not None:
            return
        try:
            self._write_item(item)
        except RecordingError as err:
            self._error = err

    def _write_item(self, item: tuple[Any, ...]) -> None:
        w = self._writer
        kind = item[0]
        if kind == "s":
            _, dev, stream, host_ns, counter, fields = item
            w.write_sample(stream, host_ns, counter, fields, device=dev)
        elif kind == "c":
            _, dev, rec = item
            w.write_corrupt(dev, rec.host_ns, rec.raw, rec.reason)
        elif kind == "l":
            _, dev, host_ns, level, text = item
            w.write_log(dev, host_ns, text, level=level)

    def _maybe_write_status(self) -> None:
        now = time.monotonic_ns()
        if now >= self._next_status_ns:
            self._next_status_ns = now + int(self.status_interval * 1e9)
            self._writer.write_status(now, self.status().as_message())

    def _writer_loop(self) -> None:
        w = self._writer
        get = self._queue.get
        self._next_status_ns = time.monotonic_ns() + int(self.status_interval * 1e9)
        try:
            while True:
                try:
                    item = get(timeout=0.05)
                except queue.Empty:
                    self._maybe_write_status()
                    w.maybe_flush()
                    continue
                if item is _STOP:
                    break
                self._write_item(item)
                self._maybe_write_status()
                w.maybe_flush()
            w.flush()
        except Exception as err:
            self._error = err
            self._stop.set()
