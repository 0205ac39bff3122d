"""What an imported recording loses, and why: logger artefacts found and counted.

Loggers that write "the last value received" at a fixed rate (the study's
ROS node writes one CSV row every 20 ms) leave three kinds of rows that are
not measurements: all-zero values before a topic's first message, the same
value repeated bit for bit while a device sends nothing (the Polaris losing
a marker), and times that jump or run backwards when the clock is stepped.
The functions here find them in one channel at a time; every row they drop
is counted in an :class:`ImportReport`, which the session keeps in its
metadata.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["ChannelQuality", "ImportReport", "fix_times", "sample_mask"]

#: A repeated value lasting longer than this is reported as a stale stretch
#: (a lost marker), not just a slow device being sampled by a faster logger.
STALE_STRETCH_S = 0.1


@dataclass
class ChannelQuality:
    """Rows of one channel (a topic, a stream, a group of CSV columns) kept and dropped.

    Attributes
    ----------
    rows : int
        Rows (messages, samples) read.
    kept : int
        Rows that became samples.
    before_first : int
        All-zero rows before the channel's first non-zero value (the logger's
        initial value, before the first message arrived).
    zero : int
        All-zero rows after that (a device sending zeros for "not seen").
    repeated : int
        Rows equal bit for bit to the row before (the logger's stale value):
        not new data.
    stale_stretches : int
        Runs of repeats lasting more than :data:`STALE_STRETCH_S`.
    stale_s : float
        Their total length, seconds.
    non_finite : int
        Rows with a NaN or infinite value.
    """

    rows: int = 0
    kept: int = 0
    before_first: int = 0
    zero: int = 0
    repeated: int = 0
    stale_stretches: int = 0
    stale_s: float = 0.0
    non_finite: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass
class ImportReport:
    """What one imported file held, what was dropped and why.

    Attributes
    ----------
    source : str
        The file read.
    format : str
        ``"study-csv"``, ``"ros1-bag"`` or ``"xdf"``.
    rows : int
        Rows (CSV) or messages/samples (bag, XDF) read.
    channels : dict of str to ChannelQuality
        Per channel (``"imu"``, ``"joints"``, ``"tool"``...).
    time : dict of str to int
        Rows dropped or moved for their time: ``"non_monotonic"`` (not after
        the row before, dropped), ``"clock_steps_back"`` (the clock stepped
        back by more than the jump threshold: later rows moved to follow on),
        ``"clock_jumps"`` (forward jumps, kept as gaps), ``"restarts"`` (a
        repeated header: the logger restarted into the same file).
    malformed : int
        Rows that could not be read (a wrong number of fields, a field that is
        not a number, a line cut short): dropped.
    events : list of str
        Each clock event, where it happened.
    warnings : list of str
        Things that look wrong but were imported as asked.
    notes : dict
        Choices made (time base per topic, conventions).
    """

    source: str
    format: str
    rows: int = 0
    channels: dict[str, ChannelQuality] = field(default_factory=dict)
    time: dict[str, int] = field(default_factory=dict)
    malformed: int = 0
    events: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    notes: dict[str, Any] = field(default_factory=dict)

    @property
    def dropped(self) -> dict[str, int]:
        """Rows dropped, by reason, summed over channels (repeats included)."""
        out = {
            "non_monotonic": int(self.time.get("non_monotonic", 0)),
            "malformed": int(self.malformed),
        }
        for q in self.channels.values():
            for key in ("before_first", "zero", "repeated", "non_finite"):
                out[key] = out.get(key, 0) + int(getattr(q, key))
        return out

    def to_dict(self) -> dict[str, Any]:
        """Plain data (for JSON and the session's metadata)."""
        return {
            "source": self.source,
            "format": self.format,
            "rows": self.rows,
            "channels": {k: v.to_dict() for k, v in self.channels.items()},
            "time": dict(self.time),
            "malformed": self.malformed,
            "dropped": self.dropped,
            "events": list(self.events),
            "warnings": list(self.warnings),
            "notes": dict(self.notes),
        }

    def __str__(self) -> str:
        name = Path(self.source).name
        lines = [f"{name} ({self.format}): {self.rows:,} rows read"]
        for key, q in self.channels.items():
            parts = [f"{q.kept:,} kept"]
            for label, value in (
                ("before the first message", q.before_first),
                ("all zero", q.zero),
                ("repeated (stale)", q.repeated),
                ("not finite", q.non_finite),
            ):
                if value:
                    parts.append(f"{value:,} {label}")
            if q.stale_stretches:
                parts.append(
                    f"{q.stale_stretches} stale stretches, {q.stale_s:.2f} s in all"
                )
            lines.append(f"  {key}: " + ", ".join(parts))
        if self.malformed:
            lines.append(f"  {self.malformed:,} malformed rows dropped")
        times = {k: v for k, v in self.time.items() if v}
        if times:
            lines.append(
                "  time: "
                + ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in times.items())
            )
        lines += [f"  {e}" for e in self.events[:10]]
        if len(self.events) > 10:
            lines.append(f"  ... and {len(self.events) - 10} more clock events")
        lines += [f"  warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def fix_times(
    t_ns: NDArray[np.int64],
    report: ImportReport,
    *,
    where: str,
    max_jump_s: float = 1.0,
) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """Monotonic times for one channel's rows, and which rows to keep.

    A row not after the last kept one is dropped (``non_monotonic``) unless
    the clock stepped back by more than ``max_jump_s``: then it and every
    later row move forward by one constant, so the step becomes one median
    period (``clock_steps_back``; the rows were written in order, only the
    clock moved). A forward jump of more than ``max_jump_s`` is kept: the
    alignment sees a gap there (``clock_jumps``). Every event is reported.

    Examples
    --------
    >>> r = ImportReport("x.csv", "study-csv")
    >>> t = np.array([0, 20, 40, 30, 60, -5000, -4980], dtype=np.int64) * 1_000_000
    >>> fixed, keep = fix_times(t, r, where="rows", max_jump_s=1.0)
    >>> keep.tolist()
    [True, True, True, False, True, True, True]
    >>> (fixed[keep] // 1_000_000).tolist(), r.time
    ([0, 20, 40, 60, 80, 100], {'non_monotonic': 1, 'clock_steps_back': 1, 'clock_jumps': 0})
    """
    t = np.asarray(t_ns, dtype=np.int64).copy()
    n = len(t)
    keep = np.ones(n, dtype=bool)
    for key in ("non_monotonic", "clock_steps_back", "clock_jumps"):
        report.time.setdefault(key, 0)
    if n < 2:
        return t, keep
    d = np.diff(t)
    pos = d[d > 0]
    period = int(np.median(pos)) if len(pos) else 1
    jump = int(max_jump_s * 1e9)
    if (d > 0).all() and (d <= jump).all():
        return t, keep  # the common case, without a Python loop
    offset = 0
    last = int(t[0])
    for i in range(1, n):
        ti = int(t[i]) + offset
        step = ti - last
        if step <= 0 and -step > jump:
            shift = last + period - ti
            offset += shift
            ti += shift
            report.time["clock_steps_back"] += 1
            report.events.append(
                f"{where} {i}: the clock stepped back by {-step / 1e9:.3f} s; the "
                "rows after it were moved to follow on"
            )
        elif step <= 0:
            keep[i] = False
            report.time["non_monotonic"] += 1
            continue
        elif step > jump:
            report.time["clock_jumps"] += 1
            report.events.append(
                f"{where} {i}: the clock jumped forward by {step / 1e9:.3f} s "
                "(kept as a gap)"
            )
        t[i] = ti
        last = ti
    return t, keep


def sample_mask(
    t_ns: NDArray[np.int64],
    values: NDArray[np.float64],
    quality: ChannelQuality,
    *,
    zero_is_missing: bool = True,
    repeats_are_stale: bool = True,
) -> NDArray[np.bool_]:
    """Which rows of one channel are measurements, counting the rest.

    Parameters
    ----------
    t_ns : ndarray of int64, shape (n,)
        The rows' times (monotonic), for the length of stale stretches.
    values : ndarray of shape (n, k)
        The values as logged (before any conversion), so that "repeated"
        means equal bit for bit.
    quality : ChannelQuality
        Filled in.
    zero_is_missing : bool, default=True
        An all-zero row is no measurement (the logger's initial value).
    repeats_are_stale : bool, default=True
        A row equal to the one before is no new measurement.

    Returns
    -------
    keep : ndarray of bool, shape (n,)

    Examples
    --------
    >>> q = ChannelQuality()
    >>> v = np.array([[0, 0], [0, 0], [1, 2], [1, 2], [1, 2], [3, 4], [0, 0]], float)
    >>> t = np.arange(7) * 60_000_000
    >>> sample_mask(t, v, q).tolist()
    [False, False, True, False, False, True, False]
    >>> q.before_first, q.repeated, q.zero, q.stale_stretches, round(q.stale_s, 2)
    (2, 2, 1, 1, 0.18)
    """
    v = np.asarray(values, dtype=np.float64)
    if v.ndim != 2:
        v = v.reshape(len(t_ns), -1)
    n = len(v)
    quality.rows += n
    finite = np.isfinite(v).all(axis=1)
    zero = (v == 0).all(axis=1) if zero_is_missing else np.zeros(n, bool)
    nonzero = np.flatnonzero(~zero & finite)
    first = int(nonzero[0]) if len(nonzero) else n
    before = np.zeros(n, dtype=bool)
    before[:first] = zero[:first]
    # bit for bit: compare the bytes, so -0.0 != 0.0 and NaN patterns count
    raw = np.ascontiguousarray(v).view(np.uint64)
    repeated = np.zeros(n, dtype=bool)
    if n > 1:
        repeated[1:] = (raw[1:] == raw[:-1]).all(axis=1)
    repeated &= ~zero & finite & repeats_are_stale
    keep = finite & ~zero & ~repeated
    quality.before_first += int(before.sum())
    quality.zero += int((zero & ~before).sum())
    quality.repeated += int(repeated.sum())
    quality.non_finite += int((~finite).sum())
    quality.kept += int(keep.sum())
    if repeated.any():
        # a stretch runs from its first (fresh) row to the next fresh one
        edges = np.diff(np.concatenate([[0], repeated.astype(np.int8), [0]]))
        starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        t = np.asarray(t_ns, dtype=np.int64)
        for a, b in zip(starts, stops, strict=True):
            end = t[b] if b < n else t[b - 1]
            length = (end - t[a - 1]) / 1e9
            if length > STALE_STRETCH_S:
                quality.stale_stretches += 1
                quality.stale_s += float(length)
    return keep
