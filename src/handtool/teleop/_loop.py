"""The teleoperation loop: glove frame in, safe tool command out."""

from __future__ import annotations

import json
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._checks import check_numbers
from .._files import written_whole
from ._command import SafetyLimits, ToolCommand
from ._sinks import CommandSink

__all__ = ["TeleopStats", "Teleoperator", "quaternion_features"]

#: How many recent latencies the live status line summarises.
RECENT = 1024


def quaternion_features(frame: Any) -> tuple[NDArray[np.float64], bool]:
    """The default input: the frame's 12 quaternions as one (48,) row.

    Parameters
    ----------
    frame : BoardFrame
        Anything with ``quaternions`` (n_sensors, 4), w first, and
        optionally ``valid`` (n_sensors,).

    Returns
    -------
    row : ndarray of shape (4 * n_sensors,)
    ok : bool
        Whether every sensor delivered a valid, finite orientation (a
        missing sensor is sensor loss, not identity).

    Examples
    --------
    >>> from types import SimpleNamespace
    >>> frame = SimpleNamespace(quaternions=np.tile([1.0, 0, 0, 0], (12, 1)),
    ...                         valid=np.ones(12, bool))
    >>> row, ok = quaternion_features(frame)
    >>> row.shape, ok
    ((48,), True)
    """
    row = np.asarray(frame.quaternions, dtype=np.float64).reshape(-1)
    valid = getattr(frame, "valid", None)
    ok = bool(np.isfinite(row).all() and (valid is None or np.all(valid)))
    return row, ok


@dataclass
class TeleopStats:
    """What a teleoperation session did, over every :meth:`Teleoperator.run`.

    Attributes
    ----------
    frames : int
        Glove frames read.
    commands : int
        Commands sent (held ones included).
    held : int
        Commands that repeated the last one (sensor loss, stale input, a
        non-finite prediction, the engage signal off).
    disengaged : int
        Frames read while the engage signal was off.
    dropped : int
        Frames the driver counted as lost while running.
    flags : dict of str to int
        How often each flag was raised.
    latencies_ns : list of int
        Frame receipt to command sent, per command computed from a frame.
    recent_ns : deque of int
        The last :data:`RECENT` of them, for the live status line.
    active_ns : int
        Time spent inside :meth:`Teleoperator.run`.

    Examples
    --------
    >>> stats = TeleopStats(frames=100, active_ns=2_000_000_000)
    >>> stats.input_rate_hz
    50.0
    >>> stats.as_dict()["latency_p99_us"] is None  # nothing sent yet
    True
    """

    frames: int = 0
    commands: int = 0
    held: int = 0
    disengaged: int = 0
    dropped: int = 0
    flags: dict[str, int] = field(default_factory=dict)
    latencies_ns: list[int] = field(default_factory=list)
    recent_ns: deque[int] = field(default_factory=lambda: deque(maxlen=RECENT))
    active_ns: int = 0

    @property
    def duration_s(self) -> float:
        """Seconds spent running."""
        return self.active_ns / 1e9

    @property
    def input_rate_hz(self) -> float:
        """Glove frames per second while running."""
        d = self.duration_s
        return self.frames / d if d > 0 else 0.0

    def latency_us(self, q: float, *, recent: bool = False) -> float:
        """The ``q``-th percentile (0-100) of frame-to-command latency, microseconds.

        ``recent=True`` looks at the last :data:`RECENT` commands only (cheap
        enough to call from the control loop); NaN before the first command.
        """
        values = self.recent_ns if recent else self.latencies_ns
        if not values:
            return float("nan")
        return float(np.percentile(np.fromiter(values, np.int64, len(values)), q) / 1e3)

    def as_dict(self) -> dict[str, Any]:
        """Summary for the session log (JSON-safe: a missing figure is None)."""

        def finite(v: float) -> float | None:
            return None if math.isnan(v) else v

        return {
            "frames": self.frames,
            "commands": self.commands,
            "held": self.held,
            "disengaged": self.disengaged,
            "dropped": self.dropped,
            "flags": dict(self.flags),
            "duration_s": self.duration_s,
            "input_rate_hz": self.input_rate_hz,
            "latency_p50_us": finite(self.latency_us(50)),
            "latency_p99_us": finite(self.latency_us(99)),
        }

    def status_line(self) -> str:
        """One line for a live display (latency over the recent commands)."""
        return (
            f"{self.frames} frames  {self.input_rate_hz:5.1f} Hz  {self.commands} cmds  "
            f"held {self.held}  dropped {self.dropped}  latency p50 "
            f"{self.latency_us(50, recent=True):.0f} us p99 "
            f"{self.latency_us(99, recent=True):.0f} us"
        )


class Teleoperator:
    """Drive an instrument from the glove: one command per frame, safely.

    For every frame the loop reads the input row, runs the fitted model's
    stepper, clamps and rate-limits the result (:class:`SafetyLimits`) and
    hands a :class:`ToolCommand` to the sink. It never extrapolates: on
    sensor loss, a stale frame, no frame for ``limits.stale_after_s``, a
    non-finite prediction, or the engage signal off, it repeats the last
    command, marked ``held`` with the reason in ``flags`` (and
    ``engaged=False`` while disengaged).

    The rate limit counts time from the last input the loop handled, capped
    at ``limits.stale_after_s``, so after a hold or a disengaged spell the
    command moves on from where it stopped at the limited rate instead of
    jumping.

    Parameters
    ----------
    device : Device
        An open glove board (anything with ``read(timeout)`` returning frames
        with ``host_ns``, ``counter`` and what ``features`` needs).
    stepper : object
        ``step(row) -> (roll, pitch, yaw, jaw)``, e.g. from
        :func:`handtool.streaming.make_stepper`.
    sink : CommandSink
        Where commands go.
    limits : SafetyLimits, default=SafetyLimits()
    start : sequence of 4 float or None, default=None
        Where the instrument is when the loop starts (roll, pitch, yaw, jaw,
        degrees): the first commands then ramp from it under the rate limit.
        ``None`` (the instrument's pose unknown) sends the first command
        unlimited, flagged ``"first"``, for the robot's own driver to move
        there with its homing profile; nothing is sent before it.
    engage : callable or None, default=None
        ``engage() -> bool``, polled every frame; while it returns False no
        motion is sent. ``None`` is always engaged.
    features : callable, default=quaternion_features
        ``features(frame) -> (row, ok)``.
    log_path : str or Path or None, default=None
        Where to write the session summary (JSON) when :meth:`run` returns
        (under a temporary name, then renamed); a run that raises writes
        none.

    Examples
    --------
    >>> from types import SimpleNamespace
    >>> class Echo:
    ...     def step(self, row):
    ...         return np.array([0.0, 0.0, 0.0, 50.0])
    >>> class Collect(CommandSink):
    ...     def __init__(self): self.got = []
    ...     def send(self, c): self.got.append(c)
    >>> sink = Collect()
    >>> op = Teleoperator(None, Echo(), sink)
    >>> frame = SimpleNamespace(host_ns=time.monotonic_ns(), counter=1,
    ...                         quaternions=np.tile([1.0, 0, 0, 0], (12, 1)), valid=np.ones(12, bool))
    >>> op.process(frame).jaw, sink.got[0].flags
    (30.0, ('first', 'clamped'))
    """

    def __init__(
        self,
        device: Any,
        stepper: Any,
        sink: CommandSink,
        *,
        limits: SafetyLimits | None = None,
        start: Sequence[float] | None = None,
        engage: Callable[[], bool] | None = None,
        features: Callable[
            [Any], tuple[NDArray[np.float64], bool]
        ] = quaternion_features,
        log_path: str | Path | None = None,
    ) -> None:
        self.device = device
        self.stepper = stepper
        self.sink = sink
        self.limits = limits if limits is not None else SafetyLimits()
        self.engage = engage
        self.features = features
        self.log_path = Path(log_path) if log_path is not None else None
        self.stats = TeleopStats()
        self._stop = threading.Event()
        self._last: NDArray[np.float64] | None = None
        if start is not None:
            pose = check_numbers(
                "start",
                start,
                low=None,
                shape=(4,),
                what="4 finite numbers",
                why="roll, pitch, yaw, jaw",
            )
            self._last, _ = self.limits.apply(pose, None, 0.0)
        self._last_input_ns: int | None = None
        self._seq = 0

    # ------------------------------------------------------------ one step
    def _elapsed(self, t_ns: int) -> float:
        """Seconds since the last input handled, capped at ``stale_after_s``."""
        dt = 0.0 if self._last_input_ns is None else (t_ns - self._last_input_ns) / 1e9
        self._last_input_ns = (
            t_ns if self._last_input_ns is None else max(t_ns, self._last_input_ns)
        )
        return min(max(dt, 0.0), self.limits.stale_after_s)

    def _engaged(self) -> bool:
        return bool(self.engage()) if self.engage is not None else True

    def process(self, frame: Any) -> ToolCommand | None:
        """Turn one frame into a command (sent to the sink); ``None`` if nothing was sent."""
        self.stats.frames += 1
        dt = self._elapsed(frame.host_ns)
        if not self._engaged():
            self.stats.disengaged += 1
            return self._hold(frame, "disengaged", engaged=False)
        stale = (time.monotonic_ns() - frame.host_ns) > self.limits.stale_after_s * 1e9
        row, ok = self.features(frame)
        if not ok or stale:
            return self._hold(frame, "sensor_loss" if not ok else "stale")
        prediction = np.asarray(self.stepper.step(row), dtype=np.float64)
        if prediction.shape != (4,) or not np.isfinite(prediction).all():
            return self._hold(frame, "non_finite")
        first = self._last is None
        out, flags = self.limits.apply(prediction, self._last, dt)
        self._last = out
        if first:
            flags = ("first", *flags)
        return self._send(frame.counter, frame.host_ns, out, held=False, flags=flags)

    def tick(self) -> ToolCommand | None:
        """No frame arrived in time: hold the last command, flagged ``stale``."""
        self._elapsed(time.monotonic_ns())
        return self._hold(None, "stale", engaged=self._engaged())

    def _hold(
        self, frame: Any, reason: str, *, engaged: bool = True
    ) -> ToolCommand | None:
        self._count(reason)
        if self._last is None:
            return None
        counter = frame.counter if frame is not None else -1
        host_ns = frame.host_ns if frame is not None else time.monotonic_ns()
        return self._send(
            counter,
            host_ns,
            self._last,
            held=True,
            engaged=engaged,
            flags=(reason,),
            from_frame=frame is not None,
        )

    def _count(self, flag: str) -> None:
        self.stats.flags[flag] = self.stats.flags.get(flag, 0) + 1

    def _send(
        self,
        counter: int,
        frame_ns: int,
        values: NDArray[np.float64],
        *,
        held: bool,
        flags: tuple[str, ...],
        engaged: bool = True,
        from_frame: bool = True,
    ) -> ToolCommand:
        cmd = ToolCommand(
            seq=self._seq,
            frame_counter=int(counter),
            frame_host_ns=int(frame_ns),
            sent_ns=time.monotonic_ns(),
            roll=float(values[0]),
            pitch=float(values[1]),
            yaw=float(values[2]),
            jaw=float(values[3]),
            engaged=engaged,
            held=held,
            flags=flags,
        )
        self.sink.send(cmd)
        self._seq += 1
        stats = self.stats
        stats.commands += 1
        if held:
            stats.held += 1  # its reason was counted by _hold
        else:
            for f in flags:
                self._count(f)
        if from_frame:
            latency = time.monotonic_ns() - frame_ns
            stats.latencies_ns.append(latency)
            stats.recent_ns.append(latency)
        return cmd

    # ----------------------------------------------------------------- loop
    def run(
        self,
        *,
        duration_s: float | None = None,
        max_frames: int | None = None,
        on_status: Callable[[TeleopStats], None] | None = None,
        status_every_s: float = 1.0,
    ) -> TeleopStats:
        """Run the loop until told to stop.

        Parameters
        ----------
        duration_s : float or None, default=None
            Return after this many seconds.
        max_frames : int or None, default=None
            Return after reading this many frames in this call.
        on_status : callable or None, default=None
            Called about every ``status_every_s`` seconds with the live
            :class:`TeleopStats` (for a status line).
        status_every_s : float, default=1.0

        Returns
        -------
        stats : TeleopStats
            The statistics over every call so far; also written to
            ``log_path`` if one was given.

        Notes
        -----
        :meth:`stop` (from another thread or a signal handler) makes it
        return after the current frame.
        """
        device_stats = getattr(self.device, "stats", None)
        dropped_at_start = getattr(device_stats, "dropped", 0)
        counted_before = self.stats.dropped
        frames_at_start = self.stats.frames
        started = time.monotonic_ns()
        deadline = None if duration_s is None else started + int(duration_s * 1e9)
        next_status = time.monotonic() + status_every_s

        mark = started

        def update() -> None:
            nonlocal mark
            now = time.monotonic_ns()
            self.stats.active_ns += now - mark
            mark = now
            self.stats.dropped = (
                counted_before + getattr(device_stats, "dropped", 0) - dropped_at_start
            )

        try:
            while not self._stop.is_set():
                if deadline is not None and time.monotonic_ns() >= deadline:
                    break
                if (
                    max_frames is not None
                    and self.stats.frames - frames_at_start >= max_frames
                ):
                    break
                frame = self.device.read(timeout=self.limits.stale_after_s)
                if frame is None:
                    self.tick()
                else:
                    self.process(frame)
                if on_status is not None and time.monotonic() >= next_status:
                    update()
                    on_status(self.stats)
                    next_status += status_every_s
        finally:
            update()
        if self.log_path is not None:
            with written_whole(self.log_path) as staged:
                staged.write_text(
                    json.dumps(self.stats.as_dict(), indent=2) + "\n", encoding="utf-8"
                )
        return self.stats

    def stop(self) -> None:
        """Ask :meth:`run` to return after the current frame (thread-safe)."""
        self._stop.set()
