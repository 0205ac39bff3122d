"""Clock models: device time to host time, one robust line per stream.

Each sample carries the host ``monotonic_ns`` at receipt, which is the true
acquisition time plus a transport delay that jitters (USB polling, the
operating system's scheduler, a serial buffer filling), and the device's own
time, which is exact but on the device's oscillator: offset from the host
clock, running a few tens of ppm fast or slow, and restarting from zero when
the device does. :func:`fit_clock` fits ``host = offset + slope * device``
robustly in every stretch between restarts, so each sample gets a time on the
host clock with the device's precision instead of the transport's jitter.

The fit works on windows of samples: in each window the fastest delivery
(the least ``host - device``) follows the clock, whatever bursts of late
deliveries do; a Theil-Sen line through the windows gives the drift, from pairs of windows on the same level when the delay floor moved
in a step during the session (a transport change, not a clock drift). The offset is the mean
delivery delay once gross outliers (a stalled transport) are set aside, so
that two streams whose transports have the same mean latency but different
jitter come out on the same clock; the residual mean latency difference
between glove and tracker is what :func:`~handtool.alignment.estimate_lag`
finds. Pass ``quantile`` to follow, say, the fastest 5 % of deliveries
instead.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import check_number
from ..exceptions import AlignmentError
from ..timeseries import Stream

__all__ = ["DEFAULT_RATES", "ClockModel", "ClockSegment", "device_time", "fit_clock"]

#: Nominal rates (Hz) of counters that tick at a fixed rate: the NDI frame
#: number counts camera frames at 60 Hz.
DEFAULT_RATES: dict[str, float] = {"polaris": 60.0}
SOURCES = ("auto", "device_time_us", "counter", "host")


def _estimate_period(host_ns: NDArray[np.int64], x: NDArray[np.float64]) -> float:
    """Host ns per device unit from the whole span, robust to a few resets."""
    dx = np.diff(x)
    dy = np.diff(host_ns).astype(np.float64)
    ok = dx > 0
    if not ok.any():
        raise AlignmentError(
            "the device counter never increases; cannot estimate its rate."
        )
    ratio = dy[ok] / dx[ok]
    med = np.median(ratio)
    keep = np.abs(ratio - med) < 0.5 * abs(med) + 1.0
    return float(np.sum(dy[ok][keep]) / np.sum(dx[ok][keep]))


def device_time(
    stream: Stream, *, source: str = "auto", rate: float | None = None
) -> tuple[NDArray[np.float64], str, float]:
    """The device's time of every sample, in nominal nanoseconds.

    Parameters
    ----------
    stream : Stream
    source : {"auto", "device_time_us", "counter", "host"}, default="auto"
        ``"device_time_us"``: the field of that name (the glove board's
        clock). ``"counter"``: the counter times the nominal period.
        ``"host"``: no device clock, the receipt times themselves.
        ``"auto"`` takes the first that the stream has: a non-negative
        ``device_time_us``; the receipt times when the stream has a
        ``device_time_us`` field that is negative (legacy board firmware: no
        clock, and a host-side counter); else the counter.
    rate : float, optional
        Nominal counter rate in Hz; from :data:`DEFAULT_RATES`, the stream's
        ``meta["rate_hz"]``, or estimated from the data.

    Returns
    -------
    x_ns : ndarray of float64
    source : str
        The source used.
    unit_ns : float
        Nominal nanoseconds per device unit (1000 for microseconds, the
        period for a counter).

    Examples
    --------
    >>> s = Stream(name="polaris", host_ns=[0, 16_700_000], counter=[60, 61])
    >>> x, src, unit = device_time(s)
    >>> src, round(unit), x.tolist()
    ('counter', 16666667, [1000000000.0, 1016666666.6666666])
    """
    if source not in SOURCES:
        raise ValueError(f"source={source!r} is not one of {SOURCES!r}.")
    if source in ("auto", "device_time_us") and "device_time_us" in stream.fields:
        dt = np.asarray(stream["device_time_us"], dtype=np.float64)
        if len(dt) and (dt >= 0).all():
            return dt * 1000.0, "device_time_us", 1000.0
        if source == "device_time_us":
            raise AlignmentError(
                f"stream {stream.name!r} has no device clock (device_time_us < 0, "
                "legacy firmware); use source='counter' or 'host'."
            )
        # legacy board firmware: no clock, and its counter is the host's own
        # count of decoded lines (a lost line does not advance it), so only
        # the receipt times are left
        source = "host"
    elif source == "device_time_us":
        raise AlignmentError(
            f"stream {stream.name!r} has no field 'device_time_us'; use "
            "source='counter' or 'host'."
        )
    if source == "host":
        return stream.host_ns.astype(np.float64), "host", 1.0
    c = stream.counter.astype(np.float64)
    rate = rate or stream.meta.get("rate_hz") or DEFAULT_RATES.get(stream.name)
    if rate:
        unit = 1e9 / float(rate)
    elif len(c) >= 2:
        unit = _estimate_period(stream.host_ns, c)
    else:
        unit = 1.0
    return c * unit, "counter", unit


@dataclass
class ClockSegment:
    """One stretch of samples between device restarts, on one straight line.

    ``host = host_ref + offset_ns + slope * (x - x_ref)`` for device time
    ``x`` (nominal ns).
    """

    start: int
    stop: int
    host_first_ns: int
    host_last_ns: int
    x_ref: float
    host_ref: int
    offset_ns: float
    slope: float

    def to_host(self, x: ArrayLike) -> NDArray[np.float64]:
        """Host ns (relative to ``host_ref``) of device times ``x``."""
        return self.offset_ns + self.slope * (
            np.asarray(x, dtype=np.float64) - self.x_ref
        )


@dataclass
class ClockModel:
    """A fitted device clock, per stream.

    Attributes
    ----------
    stream : str
    source : str
        Where the device time came from (see :func:`device_time`).
    unit_ns : float
        Nominal ns per device unit.
    segments : list of ClockSegment
        One per stretch between restarts.
    n_samples, n_duplicates, n_outliers : int
        Samples seen; repeated counters (excluded); samples whose receipt
        time is further than ``outlier_ns`` from the model (usually a
        transport hiccup). Those further than ``reject_ns`` (at least the
        reset tolerance) are masked by :meth:`times`: their device time is
        more likely corrupt than their delivery that late.
    residual_ns : dict
        ``median``, ``iqr``, ``p99`` and ``max`` of receipt minus model time:
        the transport delay above its fastest deliveries.
    """

    stream: str
    source: str
    unit_ns: float
    segments: list[ClockSegment]
    n_samples: int = 0
    n_duplicates: int = 0
    n_outliers: int = 0
    residual_ns: dict[str, float] = field(default_factory=dict)
    quantile: float | None = None
    outlier_ns: float = 0.0
    reject_ns: float = 0.0

    @property
    def n_resets(self) -> int:
        """Device restarts (counter or clock jumps) found."""
        return max(len(self.segments) - 1, 0)

    @property
    def main(self) -> ClockSegment:
        """The longest segment."""
        return max(self.segments, key=lambda s: s.stop - s.start)

    @property
    def drift_ppm(self) -> float:
        """Rate error of the device clock against the host's, in ppm.

        Positive: the device clock runs fast. Relative to the nominal unit;
        meaningless for ``source="host"`` or an estimated counter rate.
        """
        return (1.0 / self.main.slope - 1.0) * 1e6

    @property
    def offset_ns(self) -> float:
        """Host time minus device time at the first sample of the main segment."""
        seg = self.main
        return float(seg.host_ref + seg.offset_ns - seg.x_ref)

    def device_time_at(self, host_ns: int) -> float:
        """The device clock's reading (nominal ns) at a host time, main segment.

        The inverse of the model: the device time whose samples the model
        puts at ``host_ns``. Includes the stream's mean delivery latency (a
        sample taken at device time ``x`` is placed where it arrives on
        average).
        """
        seg = self.main
        return float(seg.x_ref + ((host_ns - seg.host_ref) - seg.offset_ns) / seg.slope)

    def to_host(self, x_ns: ArrayLike, host_ns: ArrayLike) -> NDArray[np.int64]:
        """Map device times to host times, choosing segments by receipt time.

        Use it for another stream on the same device clock (the HX711's
        board time, with the board's IMU model).
        """
        x = np.asarray(x_ns, dtype=np.float64)
        h = np.asarray(host_ns, dtype=np.int64)
        firsts = np.array([s.host_first_ns for s in self.segments])
        k = np.clip(
            np.searchsorted(firsts, h, side="right") - 1, 0, len(self.segments) - 1
        )
        out = np.empty(len(x), dtype=np.float64)
        for j, seg in enumerate(self.segments):
            sel = k == j
            out[sel] = seg.to_host(x[sel]) + seg.host_ref
        return np.round(out).astype(np.int64)

    def times(self, stream: Stream) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        """Model host times of the stream this model was fitted on.

        Returns the times and a mask that is False for duplicates and
        outliers.
        """
        x, _, _ = device_time(stream, source=self.source, rate=1e9 / self.unit_ns)
        out = np.empty(len(x), dtype=np.float64)
        for seg in self.segments:
            sl = slice(seg.start, seg.stop)
            out[sl] = seg.to_host(x[sl]) + seg.host_ref
        t = np.round(out).astype(np.int64)
        ok = np.ones(len(x), dtype=bool)
        if len(x) > 1:
            ok[1:] = np.diff(stream.counter) != 0
        if self.reject_ns > 0:
            ok &= np.abs(stream.host_ns - t) <= self.reject_ns
        return t, ok

    def __str__(self) -> str:
        r = self.residual_ns
        return (
            f"clock {self.stream!r} ({self.source}): drift {self.drift_ppm:+.1f} ppm, "
            f"{self.n_resets} resets, jitter median {r.get('median', 0) / 1e6:.2f} ms "
            f"p99 {r.get('p99', 0) / 1e6:.2f} ms, {self.n_outliers} outliers"
        )


def _theil_sen(
    x: NDArray[np.float64],
    y: NDArray[np.float64],
    level: NDArray[np.intp] | None = None,
) -> float:
    """Median of pairwise slopes; only pairs on the same ``level`` when given."""
    if len(x) < 2:
        return 0.0
    i, j = np.triu_indices(len(x), 1)
    dx = x[j] - x[i]
    ok = dx > 0
    if level is not None and (ok & (level[i] == level[j])).any():
        ok &= level[i] == level[j]
    if not ok.any():
        return 0.0
    return float(np.median((y[j] - y[i])[ok] / dx[ok]))


def _levels(q: NDArray[np.float64], floor_ns: float = 1e6) -> NDArray[np.intp]:
    """Level index of each window: a new level after a lasting step.

    The delay floor of a transport sometimes moves in one go and stays
    (a USB host controller, a scheduler tick, another process): such a step
    is not a clock drift, so the drift is taken from windows on one level.
    The steady climb of a drift between windows is removed first.
    """
    n = len(q)
    level = np.zeros(n, dtype=np.intp)
    if n < 6:
        return level
    dd = np.diff(q)
    dd = dd - np.median(dd)
    mad = 1.4826 * np.median(np.abs(dd - np.median(dd)))
    thr = max(floor_ns, 8.0 * mad)
    trend = np.median(np.diff(q))
    k = 0
    for w in np.flatnonzero(np.abs(dd) > thr):
        before = q[max(0, w - 2) : w + 1] - trend * np.arange(max(0, w - 2) - w, 1)
        after = q[w + 1 : w + 4] - trend * np.arange(1, len(q[w + 1 : w + 4]) + 1)
        if len(after) and abs(np.median(after) - np.median(before)) > thr:
            k += 1
            level[w + 1 :] = k
    return level


def _location(r: NDArray[np.float64], quantile: float | None) -> float:
    """The offset of residuals: a quantile, or the mean without gross outliers."""
    if quantile is not None:
        return float(np.quantile(r, quantile))
    med = np.median(r)
    q25, q75 = np.quantile(r, [0.25, 0.75])
    spread = max(q75 - q25, 1e3)  # at least 1 us
    keep = np.abs(r - med) <= 10.0 * spread
    return float(np.mean(r[keep]))


def _fit_line(
    x: NDArray[np.float64],
    y: NDArray[np.float64],
    quantile: float | None,
    slope: float | None,
) -> tuple[float, float]:
    """Offset and slope of ``y ~ offset + slope * x``, robustly."""
    d = y - x
    n = len(x)
    if slope is None:
        n_win = int(np.clip(n // 40, 1, 120))
        if n_win >= 3 and x[-1] > x[0]:
            edges = np.linspace(x[0], x[-1], n_win + 1)
            idx = np.searchsorted(x, edges)
            xm, dq = [], []
            for a, b in itertools.pairwise(idx):
                if b - a >= 5:
                    # The window's fastest delivery: the transport's floor,
                    # the steadiest delay there is. How many deliveries are
                    # held back (a USB poll, a scheduler tick, a busy
                    # machine's load coming and going) moves the median and
                    # any quantile, not the floor; a window that had no
                    # prompt one is outvoted in the Theil-Sen line.
                    xm.append(np.median(x[a:b]))
                    dq.append(d[a:b].min())
            dq_a = np.array(dq)
            s = _theil_sen(np.array(xm), dq_a, _levels(dq_a))
        else:
            s = 0.0
        slope = 1.0 + s
    r = y - slope * x
    return _location(r, quantile), float(slope)


def fit_clock(
    stream: Stream,
    *,
    source: str = "auto",
    rate: float | None = None,
    quantile: float | None = None,
    reset_tolerance_s: float = 0.25,
    min_segment: int = 20,
) -> ClockModel:
    """Fit the device clock of one stream against the host clock.

    Parameters
    ----------
    stream : Stream
        Samples with ``host_ns`` (receipt) and a device time (see
        :func:`device_time`).
    source : {"auto", "device_time_us", "counter", "host"}, default="auto"
    rate : float, optional
        Nominal counter rate in Hz (see :func:`device_time`).
    quantile : float, optional
        Place the line at this quantile of the delivery delays (0.05: the
        fastest deliveries). By default it is placed at their mean, gross
        outliers (stalls beyond ten interquartile ranges) set aside.
    reset_tolerance_s : float, default=0.25
        A jump of ``host - device`` larger than this that persists (not a
        single late sample) is a device restart: a new segment starts.
    min_segment : int, default=20
        Segments shorter than this reuse the slope of the longest one.

    Returns
    -------
    model : ClockModel

    Raises
    ------
    AlignmentError
        Fewer than two samples, or no usable device time.

    Examples
    --------
    A device clock 50 ppm slow and 3 s behind, samples delivered 1-4 ms late:

    >>> rng = np.random.default_rng(0)
    >>> dev_us = np.arange(0, 60_000_000, 10_000)          # 100 Hz for 60 s
    >>> host = 3e9 + dev_us * 1000 / (1 - 50e-6) + rng.uniform(1e6, 4e6, dev_us.size)
    >>> s = Stream(name="imu", host_ns=host.astype(np.int64),
    ...            counter=np.arange(dev_us.size), fields={"device_time_us": dev_us})
    >>> model = fit_clock(s)
    >>> round(model.drift_ppm), model.n_resets
    (-50, 0)
    >>> t, ok = model.times(s)
    >>> late_ms = (t - (3e9 + dev_us * 1000 / (1 - 50e-6))) / 1e6
    >>> print(f"{late_ms.min():.1f} {late_ms.max():.1f} ms", bool(ok.all()))
    2.5 2.5 ms True

    The receipt jitter is gone; what stays is the mean delivery delay (2.5 ms
    here), the same for every sample.
    """
    if quantile is not None:
        check_number("quantile", quantile, high=1, high_inclusive=False)
    n = len(stream)
    if n < 2:
        raise AlignmentError(
            f"stream {stream.name!r} has {n} samples; a clock model needs at least two."
        )
    x, src, unit = device_time(stream, source=source, rate=rate)
    host = stream.host_ns
    dup = np.zeros(n, dtype=bool)
    dup[1:] = np.diff(stream.counter) == 0
    if src == "host":
        seg = ClockSegment(
            0, n, int(host[0]), int(host[-1]), float(host[0]), int(host[0]), 0.0, 1.0
        )
        return ClockModel(
            stream.name, src, unit, [seg], n, int(dup.sum()), 0, {}, quantile
        )

    # --- segmentation at restarts: device time going back, or a lasting jump
    d = (host - host[0]).astype(np.float64) - (x - x[0])
    tol = reset_tolerance_s * 1e9
    dx = np.diff(x)
    jump = np.abs(np.diff(d)) > tol + 2e-3 * np.abs(dx)
    cand = np.flatnonzero((dx < 0) | jump)
    breaks = []
    m = 5
    for i in cand:
        if dx[i] < 0:
            breaks.append(i + 1)
            continue
        before = np.median(d[max(0, i - m + 1) : i + 1])
        after = np.median(d[i + 1 : i + 1 + m])
        if abs(after - before) > tol:
            breaks.append(i + 1)
    bounds = [0, *sorted(set(breaks)), n]
    spans = [(a, b) for a, b in itertools.pairwise(bounds) if b > a]

    # --- fit each segment (long ones first, so short ones can borrow a slope)
    order = sorted(range(len(spans)), key=lambda k: spans[k][0] - spans[k][1])
    fitted: dict[int, ClockSegment] = {}
    main_slope: float | None = None
    for k in order:
        a, b = spans[k]
        keep = ~dup[a:b]
        keep[0] = True
        xs = x[a:b][keep] - x[a]
        ys = (host[a:b][keep] - host[a]).astype(np.float64)
        slope = None if (b - a) >= min_segment or main_slope is None else main_slope
        offset, slope = _fit_line(xs, ys, quantile, slope)
        if main_slope is None:
            main_slope = slope
        fitted[k] = ClockSegment(
            a,
            b,
            int(host[a]),
            int(host[b - 1]),
            float(x[a]),
            int(host[a]),
            offset,
            slope,
        )
    segments = [fitted[k] for k in range(len(spans))]

    resid = np.empty(n)
    for seg in segments:
        sl = slice(seg.start, seg.stop)
        resid[sl] = (host[sl] - seg.host_ref) - seg.to_host(x[sl])
    r = resid[~dup]
    med = float(np.median(r))
    iqr = float(np.subtract(*np.quantile(r, [0.75, 0.25])))
    bound = max(10.0 * max(iqr, 1.0), 5e6) + max(med, 0.0)
    outliers = int(np.sum(np.abs(r) > bound))
    stats = {
        "median": med,
        "iqr": iqr,
        "p99": float(np.quantile(r, 0.99)),
        "max": float(np.max(np.abs(r))),
    }
    return ClockModel(
        stream=stream.name,
        source=src,
        unit_ns=unit,
        segments=segments,
        n_samples=n,
        n_duplicates=int(dup.sum()),
        n_outliers=outliers,
        residual_ns=stats,
        quantile=quantile,
        outlier_ns=bound,
        reject_ns=max(bound, tol),
    )


def summarize(models: dict[str, ClockModel]) -> dict[str, Any]:
    """Plain-data summary of several clock models, for reports."""
    return {
        k: {
            "source": m.source,
            "drift_ppm": m.drift_ppm,
            "resets": m.n_resets,
            "outliers": m.n_outliers,
            "duplicates": m.n_duplicates,
            **{f"residual_{a}_ms": v / 1e6 for a, v in m.residual_ns.items()},
        }
        for k, m in models.items()
    }
