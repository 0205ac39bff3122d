"""Cross-stream lag: when does the tracker see what the glove saw?

Each device's clock model puts its samples on the host clock up to a
constant: the device's own latency (sensor fusion, exposure, processing) and
the mean delivery delay of its transport. The difference between the
glove's and the tracker's constants is a lag that no clock fit can see. It
is found from the data: a glove sensor and the Polaris wrist marker ride on
the same rigid segment (the forearm, or the back of the hand, depending on
where the marker is strapped), so their angular velocities in their own body
frames are the same vector signal, rotated by the fixed mounting between
them and shifted by the lag.

Both orientation streams are resampled onto one grid, differenced into body
angular velocities and smoothed (``lowpass_hz``: the slow part of hand
motion carries the timing; faster bands are mostly sensor noise). A coarse
search over whole grid steps correlates the angular speeds; Brent's method
then refines the lag on the interpolated vector correlation, with the
mounting rotation fitted by Procrustes (Kabsch) at each trial lag. The
spread of the lag over independent blocks of the session gives its standard
error.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.ndimage import gaussian_filter1d
from scipy.optimize import minimize_scalar
from scipy.signal import correlate

from .._quaternion import qconj, qlog, qmul
from ..exceptions import AlignmentError
from ._resample import gaussian_sigma, make_grid, resample_orientation

__all__ = ["LagReport", "angular_velocity", "estimate_lag"]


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
        Standard error of ``lag_s`` from the spread over the blocks.
    correlation : float
        Correlation of the two angular velocities at the lag (after the best
        rotation between their frames; 1 is a perfect match).
    n_samples : int
        Grid points where both were valid.
    block_lags_s : list of float
        The lag found in each block of the session.
    confident : bool
        ``correlation >= 0.5``, ``stderr_s <= 2 ms``, the coarse peak inside
        the searched range, and at least 10 s of common data.
    max_lag_s : float
        Half-width of the searched range.
    reasons : list of str
        Why the estimate is not confident, if it is not.
    glove_sensor : str
        The glove sensor used (filled in by
        :func:`~handtool.alignment.align_session`).
    """

    lag_s: float
    stderr_s: float
    correlation: float
    n_samples: int
    block_lags_s: list[float] = field(default_factory=list)
    confident: bool = False
    max_lag_s: float = 0.5
    reasons: list[str] = field(default_factory=list)
    glove_sensor: str = ""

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
        via = f" via {self.glove_sensor!r}" if self.glove_sensor else ""
        return (
            f"tracker lags glove by {self.lag_s * 1e3:.2f} ms "
            f"+- {self.stderr_s * 1e3:.2f} ms (correlation {self.correlation:.3f} over "
            f"{self.n_samples:,} samples{via}, {len(self.block_lags_s)} blocks): {verdict}"
        )


def angular_velocity(
    q_grid: ArrayLike,
    mask: ArrayLike,
    rate: float,
    *,
    lowpass_hz: float | None = 2.0,
) -> NDArray[np.float64]:
    """Body-frame angular velocity (rad/s) of orientations on a uniform grid.

    Central differences over two grid steps, then a Gaussian low-pass that
    only counts valid points (a point with less than 90 % of its kernel
    weight valid is NaN).

    Parameters
    ----------
    q_grid : array-like of shape (m, 4)
        **(w, x, y, z)** quaternions on the grid, NaN where masked.
    mask : array-like of bool, shape (m,)
    rate : float
        Grid rate, Hz.
    lowpass_hz : float or None, default=2.0

    Returns
    -------
    omega : ndarray of shape (m, 3)
        NaN where undefined.

    Examples
    --------
    >>> from scipy.spatial.transform import Rotation
    >>> q = Rotation.from_euler("x", np.arange(100)[:, None] * 2.0, degrees=True)
    >>> w = angular_velocity(q.as_quat(scalar_first=True), np.ones(100, bool), 50.0)
    >>> np.round(np.degrees(w[50]), 6)                     # 2 deg per 20 ms
    array([100.,   0.,   0.])
    """
    q = np.asarray(q_grid, dtype=np.float64)
    m = np.asarray(mask, dtype=bool)
    out = np.full((len(q), 3), np.nan)
    if len(q) < 3:
        return out
    ok = m[:-2] & m[2:] & m[1:-1]
    w = np.zeros((len(q), 3))
    with np.errstate(invalid="ignore"):
        w[1:-1] = qlog(qmul(qconj(q[:-2]), q[2:])) * (rate / 2.0)
    valid = np.zeros(len(q), dtype=bool)
    valid[1:-1] = ok
    w[~valid] = 0.0
    if lowpass_hz is None:
        out[valid] = w[valid]
        return out
    sigma = gaussian_sigma(lowpass_hz) * rate  # in grid steps
    num = gaussian_filter1d(w, sigma, axis=0, mode="constant", truncate=3.0)
    den = gaussian_filter1d(valid.astype(float), sigma, mode="constant", truncate=3.0)
    good = den >= 0.9
    out[good] = num[good] / den[good, None]
    return out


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


def _shift(
    b: NDArray[np.float64], tau: float, lo: int, hi: int, step: int = 1
) -> NDArray[np.float64]:
    """``b`` at grid positions ``k + tau`` for k in range(lo, hi, step), interpolated."""
    pos = np.arange(lo, hi, step) + tau
    i = np.floor(pos).astype(np.intp)
    f = (pos - i)[:, None]
    inside = (i >= 0) & (i + 1 < len(b))
    i = np.clip(i, 0, len(b) - 2)
    out = b[i] * (1.0 - f) + b[i + 1] * f
    out[~inside] = np.nan
    return out


def _procrustes(a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    """Correlation of vector signals after the best rotation between them."""
    ok = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1)
    if ok.sum() < 10:
        return 0.0
    A = a[ok] - a[ok].mean(axis=0)
    B = b[ok] - b[ok].mean(axis=0)
    u, s, vt = np.linalg.svd(A.T @ B)
    d = np.sign(np.linalg.det(u @ vt))
    den = np.sqrt(np.sum(A * A) * np.sum(B * B))
    return float((s[0] + s[1] + d * s[2]) / den) if den > 0 else 0.0


def lag_from_grid(
    glove_omega: NDArray[np.float64],
    tracker_omega: NDArray[np.float64],
    rate: float,
    *,
    max_lag_s: float = 0.5,
    n_blocks: int = 8,
    lowpass_hz: float | None = 2.0,
) -> LagReport:
    """The lag between two body angular velocity signals on one grid.

    ``lowpass_hz`` is the cutoff the signals were low-passed with (see
    :func:`angular_velocity`; ``None``: not low-passed). Well below the
    grid's Nyquist rate, the fine search evaluates every other grid point,
    which carries the same information at half the cost.

    Raises
    ------
    AlignmentError
        If fewer than 50 grid points have both signals.
    """
    a, b = glove_omega, tracker_omega
    both = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1)
    n_both = int(both.sum())
    if n_both < 50:
        raise AlignmentError(
            f"the glove and tracker share only {n_both} valid grid points; the lag "
            "needs overlapping motion (is the wrist marker visible?)."
        )
    max_shift = max(1, int(np.ceil(max_lag_s * rate)))
    shifts, r = _coarse(np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1), max_shift)
    s0 = float(shifts[int(np.argmax(r))])

    # signals low-passed far below the grid rate: every other point carries
    # the same information at half the cost (not so for unfiltered ones)
    step = 2 if lowpass_hz is not None and rate / 2 >= 5 * lowpass_hz else 1

    def best(lo: int, hi: int, around: float) -> tuple[float, float]:
        res = minimize_scalar(
            lambda tau: -_procrustes(a[lo:hi:step], _shift(b, tau, lo, hi, step)),
            bounds=(around - 1.5, around + 1.5),
            method="bounded",
            options={"xatol": 1e-3},
        )
        return float(res.x), float(-res.fun)

    s_best, corr = best(0, len(a), s0)
    blocks = []
    # blocks of at least two seconds (or 50 points), as many as asked for
    n_eff = max(2, min(n_blocks, n_both // max(50, int(2 * rate))))
    edges = np.linspace(0, len(a), n_eff + 1).astype(int)
    for lo, hi in itertools.pairwise(edges):
        if both[lo:hi].sum() >= 25:
            blocks.append(best(int(lo), int(hi), s_best)[0] / rate)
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
    if n_both / rate < 10:
        reasons.append(f"only {n_both / rate:.1f} s of common data")
    return LagReport(
        lag_s=s_best / rate,
        stderr_s=stderr,
        correlation=corr,
        n_samples=n_both,
        block_lags_s=blocks,
        confident=not reasons,
        max_lag_s=max_lag_s,
        reasons=reasons,
    )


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
    rate: float = 30.0,
    lowpass_hz: float = 2.0,
    n_blocks: int = 8,
) -> LagReport:
    """Lag of the tracker behind the glove from their angular velocities.

    Parameters
    ----------
    glove_t_ns, glove_q : array-like
        Times (host clock, after the clock model) and **(w, x, y, z)**
        quaternions of the glove sensor on the segment that carries the
        tracker's marker.
    tracker_t_ns, tracker_q : array-like
        The same for the tracker's marker on that segment (``"wrist"``).
    glove_period_ns, tracker_period_ns : float
        Nominal periods of the two streams.
    glove_valid, tracker_valid : array-like of bool, optional
    max_lag_s : float, default=0.5
        Search the lag in [-max_lag_s, max_lag_s].
    rate : float, default=30.0
        Rate of the common grid, Hz.
    lowpass_hz : float, default=2.0
        Low-pass of the angular velocities (see :func:`angular_velocity`).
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
    >>> def motion(t):  # a forearm turning back and forth, irregularly
    ...     a = np.c_[30 * np.sin(2 * np.pi * 0.7 * t), 20 * np.sin(2 * np.pi * 1.3 * t + 1),
    ...               10 * np.sin(2 * np.pi * 0.4 * t)]
    ...     return Rotation.from_euler("xyz", a, degrees=True)
    >>> mount = Rotation.from_euler("y", 90, degrees=True)   # how the marker sits
    >>> tg = np.arange(0, 60, 0.01)                          # glove 100 Hz
    >>> tt = np.arange(0, 60, 1 / 60)                        # tracker 60 Hz
    >>> rep = estimate_lag((tg * 1e9).astype(np.int64),
    ...                    motion(tg).as_quat(scalar_first=True),
    ...                    ((tt + 0.0123) * 1e9).astype(np.int64),
    ...                    (motion(tt) * mount).as_quat(scalar_first=True),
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
    cut = 0.4 * rate
    qa, ma = resample_orientation(
        tg, glove_q, grid, period_ns=glove_period_ns, valid=glove_valid, lowpass_hz=cut
    )
    qb, mb = resample_orientation(
        tt,
        tracker_q,
        grid,
        period_ns=tracker_period_ns,
        valid=tracker_valid,
        lowpass_hz=cut,
    )
    return lag_from_grid(
        angular_velocity(qa, ma, rate, lowpass_hz=lowpass_hz),
        angular_velocity(qb, mb, rate, lowpass_hz=lowpass_hz),
        rate,
        max_lag_s=max_lag_s,
        n_blocks=n_blocks,
        lowpass_hz=lowpass_hz,
    )
