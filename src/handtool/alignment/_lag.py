"""Cross-stream lag: when does the tracker see what the glove saw?

Each device's clock model puts its samples on the host clock up to a
constant: the device's own latency (sensor fusion, exposure, processing) and
the fastest delivery of its transport. The difference between the glove's
and the tracker's constants is a lag that no clock fit can see. It is found
from the data: the glove's hand sensor and the Polaris wrist marker ride on
the same segment, so their angular speeds (which do not depend on how either
is mounted or on either's world frame) are the same signal, shifted by the
lag. Both are resampled with the same low-pass onto one grid, differenced
over the same baseline, and cross-correlated; a coarse search over whole
grid steps is refined by Brent's method on the interpolated correlation, and
the spread of the lag over independent blocks of the session gives its
standard error.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize_scalar
from scipy.signal import correlate

from ..exceptions import AlignmentError
from ._quat import qangle
from ._resample import make_grid, resample_orientation

__all__ = ["LagReport", "angular_speed", "estimate_lag"]


@dataclass
class LagReport:
    """The lag of the tracker behind the glove, and how sure it is.

    Attributes
    ----------
    lag_s : float
        Seconds by which the tracker's timestamps are late for the same
        motion: subtract it from the tracker's times (positive: the tracker
        shows a motion later than the glove).
    stderr_s : float
        Standard error of ``lag_s`` from the spread over ``n_blocks`` blocks.
    correlation : float
        Pearson correlation of the two angular speeds at the lag.
    n_samples : int
        Grid points where both speeds were valid.
    block_lags_s : list of float
    confident : bool
        ``correlation >= 0.5``, ``stderr_s <= 2 ms``, the peak inside the
        searched range and at least 20 s of common data.
    max_lag_s : float
        Half-width of the searched range.
    """

    lag_s: float
    stderr_s: float
    correlation: float
    n_samples: int
    block_lags_s: list[float] = field(default_factory=list)
    confident: bool = False
    max_lag_s: float = 0.5
    reasons: list[str] = field(default_factory=list)

    @property
    def lag_ns(self) -> int:
        """``lag_s`` in integer nanoseconds."""
        return round(self.lag_s * 1e9)

    def __str__(self) -> str:
        verdict = (
            "confident"
            if self.confident
            else "NOT confident: " + "; ".join(self.reasons)
        )
        return (
            f"tracker lags glove by {self.lag_s * 1e3:.2f} ms "
            f"+- {self.stderr_s * 1e3:.2f} ms (correlation {self.correlation:.2f} over "
            f"{self.n_samples:,} samples, {len(self.block_lags_s)} blocks): {verdict}"
        )


def angular_speed(
    t_ns: ArrayLike,
    q: ArrayLike,
    grid_ns: ArrayLike,
    *,
    period_ns: float,
    valid: ArrayLike | None = None,
    lowpass_hz: float = 5.0,
    baseline_s: float = 0.06,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Angular speed (rad/s) of an orientation stream on a uniform grid.

    Orientations are low-passed onto the grid, then the rotation between
    grid points ``baseline_s`` apart gives the speed at their midpoint.

    Parameters
    ----------
    t_ns : array-like of int64, shape (n,)
    q : array-like of shape (n, 4)
        **(w, x, y, z)** quaternions, NaN where missing.
    grid_ns : array-like of int64, shape (m,)
        A uniform grid.
    period_ns : float
        The stream's nominal period.
    valid : array-like of bool, optional
    lowpass_hz : float, default=5.0
    baseline_s : float, default=0.06

    Returns
    -------
    speed : ndarray of shape (m,)
        NaN where undefined.
    mask : ndarray of bool, shape (m,)

    Examples
    --------
    >>> from scipy.spatial.transform import Rotation
    >>> t = np.arange(200) * 10_000_000
    >>> q = Rotation.from_euler("x", np.arange(200)[:, None] * 0.5, degrees=True)
    >>> speed, mask = angular_speed(t, q.as_quat(scalar_first=True), t[20:180],
    ...                             period_ns=1e7)
    >>> round(float(np.degrees(np.nanmedian(speed))), 6)    # 0.5 deg per 10 ms
    50.0
    """
    grid = np.asarray(grid_ns, dtype=np.int64)
    step = float(np.median(np.diff(grid))) if len(grid) > 1 else 1.0
    qg, m = resample_orientation(
        t_ns, q, grid, period_ns=period_ns, valid=valid, lowpass_hz=lowpass_hz
    )
    h = max(1, round(baseline_s * 1e9 / step / 2))
    speed = np.full(len(grid), np.nan)
    mask = np.zeros(len(grid), dtype=bool)
    if len(grid) > 2 * h:
        ok = m[: -2 * h] & m[2 * h :] & m[h:-h]
        a, b = qg[: -2 * h], qg[2 * h :]
        w = np.full(len(a), np.nan)
        w[ok] = qangle(a[ok], b[ok]) / (2 * h * step / 1e9)
        speed[h:-h] = w
        mask[h:-h] = ok
    return speed, mask


def _pearson(a: NDArray, b: NDArray) -> float:
    if len(a) < 3:
        return 0.0
    a = a - a.mean()
    b = b - b.mean()
    den = np.sqrt((a * a).sum() * (b * b).sum())
    return float((a * b).sum() / den) if den > 0 else 0.0


def _coarse(
    a: NDArray, b: NDArray, max_shift: int
) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """Masked Pearson correlation of ``a[k]`` with ``b[k + s]`` for |s| <= max_shift."""
    ma, mb = np.isfinite(a), np.isfinite(b)
    a0, b0 = np.where(ma, a, 0.0), np.where(mb, b, 0.0)
    fa, fb = ma.astype(float), mb.astype(float)

    def xc(u: NDArray, v: NDArray) -> NDArray:
        # sum_k u[k] v[k + s], for s = -(n-1) .. n-1
        return correlate(v, u, mode="full", method="fft")

    n = len(a)
    count = xc(fa, fb)
    sa, sb = xc(a0, fb), xc(fa, b0)
    saa, sbb = xc(a0 * a0, fb), xc(fa, b0 * b0)
    sab = xc(a0, b0)
    shifts = np.arange(-(n - 1), n)
    sel = np.abs(shifts) <= max_shift
    count, sa, sb, saa, sbb, sab = (v[sel] for v in (count, sa, sb, saa, sbb, sab))
    with np.errstate(invalid="ignore", divide="ignore"):
        cov = sab - sa * sb / count
        var = (saa - sa**2 / count) * (sbb - sb**2 / count)
        r = np.where(
            (count > 10) & (var > 0), cov / np.sqrt(np.maximum(var, 1e-300)), -np.inf
        )
    return shifts[sel], r


def _shifted_corr(a: NDArray, b: NDArray, tau_steps: float, lo: int, hi: int) -> float:
    """Pearson of a[k] and b at k + tau_steps (linear interpolation), k in [lo, hi)."""
    k = np.arange(lo, hi)
    pos = k + tau_steps
    i = np.floor(pos).astype(np.intp)
    f = pos - i
    inside = (i >= 0) & (i + 1 < len(b))
    i = np.clip(i, 0, len(b) - 2)
    bv = b[i] * (1 - f) + b[i + 1] * f
    av = a[k]
    ok = inside & np.isfinite(av) & np.isfinite(bv)
    return _pearson(av[ok], bv[ok])


def estimate_lag(
    glove_t_ns: ArrayLike,
    glove_q: ArrayLike,
    tracker_t_ns: ArrayLike,
    tracker_q: ArrayLike,
    *,
    glove_period_ns: float,
    tracker_period_ns: float,
    glove_valid: ArrayLike | None = None,
    tracker_valid: ArrayLike | None = None,
    max_lag_s: float = 0.5,
    rate: float = 50.0,
    lowpass_hz: float = 5.0,
    baseline_s: float = 0.06,
    n_blocks: int = 8,
) -> LagReport:
    """Lag of the tracker behind the glove from their angular speeds.

    Parameters
    ----------
    glove_t_ns, glove_q : array-like
        Times (host clock, after the clock model) and **(w, x, y, z)**
        quaternions of the glove sensor on the tracked segment (``"hand"``).
    tracker_t_ns, tracker_q : array-like
        The same for the tracker's marker on that segment (``"wrist"``).
    glove_period_ns, tracker_period_ns : float
        Nominal periods of the two streams.
    glove_valid, tracker_valid : array-like of bool, optional
    max_lag_s : float, default=0.5
        Search the lag in [-max_lag_s, max_lag_s].
    rate : float, default=50.0
        Rate of the correlation grid, Hz.
    lowpass_hz, baseline_s : float
        See :func:`angular_speed`.
    n_blocks : int, default=8
        Blocks for the standard error.

    Returns
    -------
    report : LagReport

    Raises
    ------
    AlignmentError
        If the streams do not overlap or share too few valid samples.

    Examples
    --------
    >>> from scipy.spatial.transform import Rotation
    >>> rng = np.random.default_rng(1)
    >>> def motion(t):  # a wrist rotating back and forth, irregularly
    ...     a = 30 * np.sin(2 * np.pi * 0.7 * t) + 20 * np.sin(2 * np.pi * 1.9 * t + 1)
    ...     return Rotation.from_euler("y", a[:, None], degrees=True).as_quat(scalar_first=True)
    >>> tg = np.arange(0, 60, 0.01)                        # glove 100 Hz
    >>> tt = np.arange(0, 60, 1 / 60)                      # tracker 60 Hz
    >>> rep = estimate_lag((tg * 1e9).astype(np.int64), motion(tg),
    ...                    ((tt + 0.0123) * 1e9).astype(np.int64), motion(tt),
    ...                    glove_period_ns=1e7, tracker_period_ns=1e9 / 60)
    >>> round(rep.lag_s * 1000, 1), rep.confident
    (12.3, True)
    """
    tg = np.asarray(glove_t_ns, dtype=np.int64)
    tt = np.asarray(tracker_t_ns, dtype=np.int64)
    if len(tg) < 2 or len(tt) < 2:
        raise AlignmentError(
            "lag estimation needs at least two samples in each stream."
        )
    start, stop = max(tg[0], tt[0]), min(tg[-1], tt[-1])
    grid = make_grid(int(start), int(stop), rate)
    a, ma = angular_speed(
        tg,
        glove_q,
        grid,
        period_ns=glove_period_ns,
        valid=glove_valid,
        lowpass_hz=lowpass_hz,
        baseline_s=baseline_s,
    )
    b, mb = angular_speed(
        tt,
        tracker_q,
        grid,
        period_ns=tracker_period_ns,
        valid=tracker_valid,
        lowpass_hz=lowpass_hz,
        baseline_s=baseline_s,
    )
    both = int(np.sum(ma & mb))
    if both < 50:
        raise AlignmentError(
            f"the glove and tracker share only {both} valid grid points; the lag "
            "needs overlapping motion (is the wrist marker visible?)."
        )
    max_shift = int(np.ceil(max_lag_s * rate))
    shifts, r = _coarse(a, b, max_shift)
    k = int(np.argmax(r))
    s0 = float(shifts[k])
    lo, hi = 0, len(a)

    def best(lo_: int, hi_: int, around: float) -> tuple[float, float]:
        res = minimize_scalar(
            lambda s: -_shifted_corr(a, b, s, lo_, hi_),
            bounds=(around - 1.5, around + 1.5),
            method="bounded",
            options={"xatol": 1e-4},
        )
        return float(res.x), float(-res.fun)

    s_best, corr = best(lo, hi, s0)
    blocks = []
    edges = np.linspace(lo, hi, n_blocks + 1).astype(int)
    for b0, b1 in itertools.pairwise(edges):
        if np.sum(ma[b0:b1] & mb[b0:b1]) >= 50:
            blocks.append(best(int(b0), int(b1), s_best)[0] / rate)
    lag = s_best / rate
    stderr = (
        float(np.std(blocks, ddof=1) / np.sqrt(len(blocks)))
        if len(blocks) >= 2
        else np.inf
    )
    reasons = []
    if corr < 0.5:
        reasons.append(f"correlation {corr:.2f} < 0.5")
    if not stderr <= 2e-3:
        reasons.append(f"standard error {stderr * 1e3:.2f} ms > 2 ms")
    if abs(s0) >= max_shift:
        reasons.append(f"peak at the edge of the search range (+-{max_lag_s} s)")
    if both / rate < 20:
        reasons.append(f"only {both / rate:.1f} s of common data")
    return LagReport(
        lag_s=lag,
        stderr_s=stderr,
        correlation=corr,
        n_samples=both,
        block_lags_s=blocks,
        confident=not reasons,
        max_lag_s=max_lag_s,
        reasons=reasons,
    )
