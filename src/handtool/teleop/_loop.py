"""The teleoperation loop: glove frame in, safe tool command out."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._command import SafetyLimits, ToolCommand
from ._sinks import CommandSink

__all__ = ["TeleopStats", "Teleoperator", "quaternion_features"]


def quaternion_features(frame: Any) -> tuple[NDArray[np.float64], bool]:
    """The default input: the frame's 12 quaternions as one (48,) row.

    Returns the row and whether every sensor delivered a valid, finite
    orientation (a missing sensor is sensor loss, not identity).
    """
    row = np.asarray(frame.quaternions, dtype=np.float64).reshape(-1)
    valid = getattr(frame, "valid", None)
    ok = bool(np.isfinite(row).all() and (valid is None or np.all(valid)))
    return row, ok


@dataclass
class TeleopStats:
    """What a teleoperation session did.

    Attributes
    ----------
    frames : int
        Glove frames read.
    commands : int
        Commands sent (held ones included).
    held : int
        Commands that repeated the last good one (sensor loss, stale input,
        a non-finite prediction).
    disengaged : int
        Frames processed while the engage signal was off (nothing sent).
    dropped : int
        Frames the driver counted as lost during the session.
    flags : dict of str to int
        How often each flag was raised.
    latencies_ns : list of int
        Frame receipt to command sent, per command computed from a frame.
    started_ns, stopped_ns : int
        Host monotonic_ns of start and stop.
    """

    frames: int = 0
    commands: int = 0
    held: int = 0
    disengaged: int = 0
    dropped: int = 0
    flags: dict[str, int] = field(default_factory=dict)
    latencies_ns: list[int] = field(default_factory=list)
    started_ns: int = 0
    stopped_ns: int = 0

    @property
    def duration_s(self) -> float:
        """Seconds between start and stop."""
        end = self.stopped_ns or time.monotonic_ns()
        return max(end - self.started_ns, 0) / 1e9

    @property
    def input_rate_hz(self) -> float:
        """Glove frames per second."""
        d = self.duration_s
        return self.frames / d if d > 0 else 0.0

    def latency_us(self, q: float) -> float:
        """The ``q``-th percentile (0-100) of frame-to-command latency, microseconds."""
        if not self.latencies_ns:
            return float("nan")
        return float(np.percentile(np.asarray(self.latencies_ns), q) / 1e3)

    def as_dict(self) -> dict[str, Any]:
        """Summary for the session log."""
        return {
            "frames": self.frames,
            "commands": self.commands,
            "held": self.held,
            "disengaged": self.disengaged,
            "dropped": self.dropped,
            "flags": dict(self.flags),
            "duration_s": self.duration_s,
            "input_rate_hz": self.input_rate_hz,
            "latency_p50_us": self.latency_us(50),
            "latency_p99_us": self.latency_us(99),
        }

    def status_line(self) -> str:
        """One line for a live display."""
        return (
            f"{self.frames} frames  {self.input_rate_hz:5.1f} Hz  {self.commands} cmds  "
            f"held {self.held}  dropped {self.dropped}  latency p50 {self.latency_us(50):.0f} us "
            f"p99 {self.latency_us(99):.0f} us"
        )


class Teleoperator:
    """Drive an instrument from the glove: one command per frame, safely.

    For every frame the loop reads the input row, runs the fitted model's
    stepper, clamps and rate-limits the result (:class:`SafetyLimits`) and
    hands a :class:`ToolCommand` to the sink. It never extrapolates: on
    sensor loss, a stale frame, no frame for ``limits.stale_after_s``, or a
    non-finite prediction it repeats the last good command, marked ``held``
    with the reason in ``flags``.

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
    engage : callable or None, default=None
        ``engage() -> bool``, polled every frame; while it returns False no
        motion is sent. ``None`` is always engaged.
    features : callable, default=quaternion_features
        ``features(frame) -> (row, ok)``.
    log_path : str or Path or None, default=None
        Where to write the session summary (JSON) when the loop stops.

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
    (30.0, ('clamped',))
    """

    def __init__(
        self,
        device: Any,
        stepper: Any,
        sink: CommandSink,
        *,
        limits: SafetyLimits | None = None,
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
        self.stats = TeleopStats(started_ns=time.monotonic_ns())
        self._stop = threading.Event()
        self._last: NDArray[np.float64] | None = None
        self._last_frame_ns: int | None = None
        self._seq = 0

    # ------------------------------------------------------------ one step
    def process(self, frame: Any) -> ToolCommand | None:
        """Turn one frame into a command (sent to the sink); ``None`` if nothing was sent."""
        self.stats.frames += 1
        now = time.monotonic_ns()
        stale = (now - frame.host_ns) > self.limits.stale_after_s * 1e9
        row, ok = self.features(frame)
        if not ok or stale:
            return self._hold(frame, "sensor_loss" if not ok else "stale")
        prediction = np.asarray(self.stepper.step(row), dtype=np.float64)
        if prediction.shape != (4,) or not np.isfinite(prediction).all():
            return self._hold(frame, "non_finite")
        engaged = self.engage() if self.engage is not None else True
        if not engaged:
            self.stats.disengaged += 1
            return None
        dt = (
            (frame.host_ns - self._last_frame_ns) / 1e9
            if self._last_frame_ns is not None
            else 0.0
        )
        previous = self._last
        out, flags = self.limits.apply(prediction, previous, dt)
        self._last, self._last_frame_ns = out, frame.host_ns
        return self._send(frame.counter, frame.host_ns, out, held=False, flags=flags)

    def tick(self) -> ToolCommand | None:
        """No frame arrived in time: hold the last command, flagged ``stale``."""
        return self._hold(None, "stale")

    def _hold(self, frame: Any, reason: str) -> ToolCommand | None:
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
        from_frame: bool = True,
    ) -> ToolCommand:
        sent = time.monotonic_ns()
        cmd = ToolCommand(
            seq=self._seq,
            frame_counter=int(counter),
            frame_host_ns=int(frame_ns),
            sent_ns=sent,
            roll=float(values[0]),
            pitch=float(values[1]),
            yaw=float(values[2]),
            jaw=float(values[3]),
            engaged=True,
            held=held,
            flags=flags,
        )
        self.sink.send(cmd)
        self._seq += 1
        self.stats.commands += 1
        if held:
            self.stats.held += 1  # its reason was counted by _hold
        else:
            for f in flags:
                self._count(f)
        if from_frame:
            self.stats.latencies_ns.append(time.monotonic_ns() - frame_ns)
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
        """Run until :meth:`stop`, ``duration_s`` or ``max_frames``; returns the stats.

        ``on_status`` is called about every ``status_every_s`` seconds with
        the live statistics (for a status line).
        """
        dropped_at_start = getattr(getattr(self.device, "stats", None), "dropped", 0)
        self.stats.started_ns = time.monotonic_ns()
        deadline = (
            None
            if duration_s is None
            else self.stats.started_ns + int(duration_s * 1e9)
        )
        next_status = time.monotonic() + status_every_s
        try:
            while not self._stop.is_set():
                if deadline is not None and time.monotonic_ns() >= deadline:
                    break
                if max_frames is not None and self.stats.frames >= max_frames:
                    break
                frame = self.device.read(timeout=self.limits.stale_after_s)
                if frame is None:
                    self.tick()
                else:
                    self.process(frame)
                if on_status is not None and time.monotonic() >= next_status:
                    self._update_dropped(dropped_at_start)
                    on_status(self.stats)
                    next_status += status_every_s
        finally:
            self.stats.stopped_ns = time.monotonic_ns()
            self._update_dropped(dropped_at_start)
            if self.log_path is not None:
                self.log_path.write_text(
                    json.dumps(self.stats.as_dict(), indent=2) + "\n", encoding="utf-8"
                )
        return self.stats

    def _update_dropped(self, at_start: int) -> None:
        self.stats.dropped = (
            getattr(getattr(self.device, "stats", None), "dropped", 0) - at_start
        )

    def stop(self) -> None:
        """Ask :meth:`run` to return after the current frame (thread-safe)."""
        self._stop.set()
