"""The tool command a teleoperation loop sends, and the safety rules it obeys."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._checks import check_number, check_numbers
from ..rotations import angle_difference, wrap_degrees

__all__ = ["SafetyLimits", "ToolCommand"]


@dataclass(frozen=True, slots=True)
class ToolCommand:
    """One command to the instrument.

    Parameters
    ----------
    seq : int
        Command sequence number, from 0.
    frame_counter : int
        The glove frame it was computed from (the board's sequence number).
    frame_host_ns : int
        Host ``time.monotonic_ns()`` when that frame was received.
    sent_ns : int
        Host ``time.monotonic_ns()`` just before the command was handed to the sink.
    roll, pitch, yaw, jaw : float
        Degrees; roll/pitch/yaw are the tool's orientation relative to the
        wrist, jaw its opening (0-30 deg on a Castroviejo needle holder).
    engaged : bool
        Whether the operator's engage signal was on.
    held : bool
        True when this repeats the last good command because the input was
        lost or stale; the instrument should stay where it is.
    flags : tuple of str
        Why the command differs from the raw prediction: ``"clamped"``,
        ``"rate_limited"``, ``"stale"``, ``"sensor_loss"``, ``"non_finite"``.

    Examples
    --------
    >>> cmd = ToolCommand(seq=0, frame_counter=7, frame_host_ns=1, sent_ns=2,
    ...                   roll=1.0, pitch=2.0, yaw=3.0, jaw=4.0)
    >>> cmd.as_dict()["jaw"]
    4.0
    """

    seq: int
    frame_counter: int
    frame_host_ns: int
    sent_ns: int
    roll: float
    pitch: float
    yaw: float
    jaw: float
    engaged: bool = True
    held: bool = False
    flags: tuple[str, ...] = ()

    def as_dict(self) -> dict[str, Any]:
        """Plain data for JSON."""
        return {
            "seq": self.seq,
            "frame_counter": self.frame_counter,
            "frame_host_ns": self.frame_host_ns,
            "sent_ns": self.sent_ns,
            "roll": self.roll,
            "pitch": self.pitch,
            "yaw": self.yaw,
            "jaw": self.jaw,
            "engaged": self.engaged,
            "held": self.held,
            "flags": list(self.flags),
        }


@dataclass(frozen=True)
class SafetyLimits:
    """What the instrument accepts, and how fast a command may change.

    Parameters
    ----------
    low : tuple of 4 float, default=(-180, -90, -180, 0)
        Lowest roll, pitch, yaw, jaw (degrees).
    high : tuple of 4 float, default=(180, 90, 180, 30)
        Highest roll, pitch, yaw, jaw (degrees). The jaw of a Castroviejo
        needle holder opens 0-30 deg.
    max_rate : tuple of 4 float, default=(360, 360, 360, 120)
        Largest change per second of each output (deg/s); faster predictions
        are followed at this rate.
    stale_after_s : float, default=0.1
        A frame older than this (or no frame for this long) holds the last
        command: five frame periods at 50 Hz.

    Examples
    --------
    >>> SafetyLimits().high[3]
    30.0
    """

    low: tuple[float, float, float, float] = (-180.0, -90.0, -180.0, 0.0)
    high: tuple[float, float, float, float] = (180.0, 90.0, 180.0, 30.0)
    max_rate: tuple[float, float, float, float] = (360.0, 360.0, 360.0, 120.0)
    stale_after_s: float = 0.1
    _arrays: dict[str, NDArray[np.float64]] = field(
        init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        arrays = {}
        for name in ("low", "high", "max_rate"):
            value = check_numbers(
                name,
                getattr(self, name),
                low=0.0 if name == "max_rate" else None,
                shape=(4,),
                what="4 finite numbers",
                why="roll, pitch, yaw, jaw",
            )
            object.__setattr__(self, name, tuple(float(v) for v in value))
            arrays[name] = value
        if np.any(arrays["low"] > arrays["high"]):
            raise ValueError(f"low={self.low!r} must not exceed high={self.high!r}.")
        check_number("stale_after_s", self.stale_after_s)
        # Only an axis whose limits span the full circle may move across +-180.
        arrays["wraps"] = np.array(
            [*(arrays["high"][:3] - arrays["low"][:3] >= 360.0), False]
        )
        object.__setattr__(self, "_arrays", arrays)

    def apply(
        self,
        target: NDArray[np.float64],
        previous: NDArray[np.float64] | None,
        dt_s: float,
    ) -> tuple[NDArray[np.float64], tuple[str, ...]]:
        """Clamp ``target`` to the limits and move at most ``max_rate * dt_s`` from ``previous``.

        Angles (the first three outputs) move along the shorter way round
        when their limits span the whole circle; with narrower limits the
        path stays inside them, never through the excluded arc.

        Examples
        --------
        >>> limits = SafetyLimits()
        >>> out, flags = limits.apply(np.array([0.0, 0.0, 0.0, 45.0]), None, 0.02)
        >>> out[3], flags
        (np.float64(30.0), ('clamped',))
        >>> out, flags = limits.apply(np.array([90.0, 0.0, 0.0, 10.0]), np.zeros(4), 0.02)
        >>> out.round(3).tolist(), flags
        ([7.2, 0.0, 0.0, 2.4], ('rate_limited',))
        >>> narrow = SafetyLimits(low=(-170, -90, -180, 0), high=(170, 90, 180, 30))
        >>> out, _ = narrow.apply(np.array([-160.0, 0, 0, 0]), np.array([160.0, 0, 0, 0]), 0.02)
        >>> float(out[0])  # the long way round, inside the limits
        152.8
        """
        a = self._arrays
        flags: list[str] = []
        out = np.array(target, dtype=np.float64)
        out[:3] = wrap_degrees(out[:3])
        clamped = np.clip(out, a["low"], a["high"])
        if np.any(clamped != out):
            flags.append("clamped")
        out = clamped
        if previous is not None:
            step = out - previous
            wraps = a["wraps"]
            step[wraps] = angle_difference(out[wraps], previous[wraps])
            limit = a["max_rate"] * max(dt_s, 0.0)
            limited = np.clip(step, -limit, limit)
            if np.any(limited != step):
                flags.append("rate_limited")
                out = previous + limited
                out[:3] = wrap_degrees(out[:3])
                out = np.clip(out, a["low"], a["high"])
        return out, tuple(flags)
