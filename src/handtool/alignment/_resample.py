"""Resampling onto a uniform grid, never across a gap.

A grid point gets a value only when the two samples around it are both
valid and at most ``max_gap`` nominal periods apart; otherwise it is NaN and
its mask is False. Orientations are interpolated by Slerp, everything else
linearly. Before a stream is decimated (native rate above the grid's) it is
low-passed with a Gaussian kernel around each grid point, within the same
gap-free segment only, truncated symmetrically at a segment's ends, and
fitted local-linearly (a weighted line, not a weighted mean), so a steady
trend is never biased however the samples sit around the grid point. For
orientations the kernel works on rotation vectors relative to the Slerp
value (a one-step Karcher mean on the rotation group), never on quaternion
components.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import check_number
from .._quaternion import qexp, qmul, qslerp
from ..exceptions import AlignmentError

__all__ = ["gaussian_sigma", "make_grid", "resample_linear", "resample_orientation"]

#: Grid points processed at once (bounds the memory of the kernel step).
_CHUNK = 4096


def make_grid(start_ns: int, stop_ns: int, rate: float) -> NDArray[np.int64]:
    """Grid times from ``start_ns`` (inclusive) to ``stop_ns`` (inclusive).

    Examples
    --------
    >>> make_grid(0, 100_000_000, 30.0).tolist()
    [0, 33333333, 66666667, 100000000]
    """
    check_number("rate", rate)
    if stop_ns < start_ns:
        raise AlignmentError(
            f"the streams do not overlap in time (start {start_ns} ns after stop "
            f"{stop_ns} ns); record them together."
        )
    n = int(np.floor((stop_ns - start_ns) * rate / 1e9 + 1e-9)) + 1
    return start_ns + np.round(np.arange(n) * (1e9 / rate)).astype(np.int64)


def gaussian_sigma(cutoff_hz: float) -> float:
    """Standard deviation (s) of the Gaussian kernel with -3 dB at ``cutoff_hz``.

    Examples
    --------
    >>> round(gaussian_sigma(12.0) * 1000, 2)
    11.04
    """
    return float(np.sqrt(np.log(2.0)) / (2.0 * np.pi * cutoff_hz))


def _gaps(
    t: NDArray[np.int64], max_gap_ns: float, counter: NDArray[np.int64] | None = None
) -> NDArray[np.bool_]:
    """``gap[i]``: samples ``i`` and ``i + 1`` must not be interpolated between."""
    gap = np.diff(t) > max_gap_ns
    if counter is not None:
        gap |= np.diff(counter) != 1
    return gap


def _brackets(
    t: NDArray[np.int64], grid: NDArray[np.int64], gap: NDArray[np.bool_]
) -> tuple[NDArray[np.intp], NDArray[np.float64], NDArray[np.bool_]]:
    """Left neighbour, fraction and validity of each grid point."""
    n = len(t)
    if n < 2:
        return (
            np.zeros(len(grid), np.intp),
            np.zeros(len(grid)),
            np.zeros(len(grid), bool),
        )
    i = np.searchsorted(t, grid, side="right") - 1
    # a grid point exactly on the last sample is inside the data
    i = np.where((i == n - 1) & (grid == t[-1]), n - 2, i)
    ok = (i >= 0) & (i < n - 1)
    ic = np.clip(i, 0, n - 2)
    # a grid point on a sample is that sample, whatever its neighbours
    ok &= ~gap[ic] | (grid == t[ic]) | (grid == t[ic + 1])
    span = (t[ic + 1] - t[ic]).astype(np.float64)
    frac = np.where(ok, (grid - t[ic]) / np.where(span > 0, span, 1.0), 0.0)
    return ic, frac, ok


def _local_linear(
    w: NDArray[np.float64], dt: NDArray[np.float64], y: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Intercept at dt = 0 of a weighted line through ``y``, per grid point.

    ``w`` is (G, K, C) weights of K window samples for C columns, ``dt``
    (G, K) their time offsets, ``y`` (G, K, C, D) the values. A local-linear
    kernel smoother: unlike a weighted mean it has no bias for a steady trend
    when the samples sit unevenly around the grid point. Falls back to the
    weighted mean where the line is undetermined.
    """
    dts = dt * 1e-6  # ms, for conditioning
    sw = w.sum(axis=1)
    wt = w * dts[:, :, None]
    st = wt.sum(axis=1)
    stt = (wt * dts[:, :, None]).sum(axis=1)
    sy = np.einsum("gkc,gkcd->gcd", w, y)
    sty = np.einsum("gkc,gkcd->gcd", wt, y)
    den = sw * stt - st * st
    good = den > 1e-9 * np.maximum(sw * stt, 1e-300)
    safe = np.where(good, den, 1.0)[..., None]
    a = (stt[..., None] * sy - st[..., None] * sty) / safe
    mean = sy / np.where(sw > 0, sw, 1.0)[..., None]
    return np.where(good[..., None], a, mean)


def _kernel(
    t: NDArray[np.int64],
    grid: NDArray[np.int64],
    i: NDArray[np.intp],
    sigma_ns: float,
    period_ns: float,
    gap: NDArray[np.bool_],
) -> tuple[NDArray[np.intp], NDArray[np.float64], NDArray[np.float64]]:
    """Window sample indices and Gaussian weights around each grid point.

    Only samples of the grid point's own gap-free segment count, and the
    window is cut to the same half-width on both sides.
    """
    seg = np.concatenate([[0], np.cumsum(gap)])
    starts = np.concatenate([[0], np.flatnonzero(gap) + 1])
    stops = np.concatenate([np.flatnonzero(gap), [len(t) - 1]])
    s = seg[i]
    half = np.minimum(
        np.minimum(grid - t[starts][s], t[stops][s] - grid), 3.0 * sigma_ns
    )
    k = max(int(np.ceil(3.0 * sigma_ns / max(period_ns, 1.0))), 1)
    offsets = np.arange(-k + 1, k + 1)
    j = np.clip(i[:, None] + offsets[None, :], 0, len(t) - 1)
    dt = (t[j] - grid[:, None]).astype(np.float64)
    w = np.exp(-0.5 * (dt / sigma_ns) ** 2)
    w *= (np.abs(dt) <= half[:, None] + 1e-6) & (seg[j] == s[:, None])
    return j, w, dt


def _prepare(
    t_ns: ArrayLike, valid: ArrayLike | None, n: int
) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    t = np.asarray(t_ns, dtype=np.int64)
    if t.shape != (n,):
        raise ValueError(f"t_ns must have shape ({n},), got {t.shape!r}.")
    if len(t) > 1 and (np.diff(t) < 0).any():
        raise AlignmentError(
            "sample times must not decrease; fit and apply a clock model "
            "(handtool.alignment.fit_clock) before resampling."
        )
    ok = np.ones(n, dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    return t, ok


def resample_orientation(
    t_ns: ArrayLike,
    q: ArrayLike,
    grid_ns: ArrayLike,
    *,
    period_ns: float,
    valid: ArrayLike | None = None,
    max_gap: float = 1.5,
    lowpass_hz: float | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Resample orientations on a grid by Slerp, optionally low-passed, gaps masked.

    Parameters
    ----------
    t_ns : array-like of int64, shape (n,)
        Sample times on the host clock, non-decreasing.
    q : array-like of shape (n, 4) or (n, k, 4)
        Unit quaternions, **(w, x, y, z) scalar first**; ``k`` sensors
        sharing the sample times. NaN where missing.
    grid_ns : array-like of int64, shape (m,)
    period_ns : float
        Nominal sample period; gaps are measured in it.
    valid : array-like of bool, shape (n,) or (n, k), optional
        False for missing samples (NaN quaternions are missing anyway).
    max_gap : float, default=1.5
        Neighbours further apart than this many periods are a gap.
    lowpass_hz : float, optional
        -3 dB cutoff of the Gaussian anti-alias kernel; none when omitted.

    Returns
    -------
    q_grid : ndarray of shape (m, 4) or (m, k, 4)
        Canonical sign (w >= 0); NaN where masked.
    mask : ndarray of bool, shape (m,) or (m, k)

    Examples
    --------
    >>> from scipy.spatial.transform import Rotation
    >>> t = np.arange(5) * 10_000_000                      # 100 Hz
    >>> q = Rotation.from_euler("z", [[0], [10], [20], [30], [40]], degrees=True)
    >>> q = q.as_quat(scalar_first=True)
    >>> q[2] = np.nan                                      # one lost sample
    >>> out, mask = resample_orientation(t, q, [5_000_000, 25_000_000, 35_000_000],
    ...                                  period_ns=10_000_000)
    >>> mask.tolist()
    [True, False, True]
    >>> Rotation.from_quat(out[[0, 2]], scalar_first=True).as_euler("zyx", degrees=True)[:, 0]
    array([ 5., 35.])
    """
    qa = np.asarray(q, dtype=np.float64)
    single = qa.ndim == 2
    if single:
        qa = qa[:, None, :]
    if qa.ndim != 3 or qa.shape[-1] != 4:
        raise ValueError(f"q must have shape (n, 4) or (n, k, 4), got {np.shape(q)!r}.")
    n, ncol, _ = qa.shape
    t, _ = _prepare(t_ns, None, n)
    v = np.ones((n, ncol), bool) if valid is None else np.asarray(valid, dtype=bool)
    if v.ndim == 1:
        v = np.repeat(v[:, None], ncol, axis=1)
    if v.shape != (n, ncol):
        raise ValueError(
            f"valid must have shape ({n},) or ({n}, {ncol}), got {v.shape!r}."
        )
    v = v & np.isfinite(qa).all(axis=2)
    grid = np.asarray(grid_ns, dtype=np.int64)
    m = len(grid)
    out = np.empty((m, ncol, 4))
    mask = np.zeros((m, ncol), dtype=bool)
    if n >= 2 and m:
        # brk[i, c]: no interpolation between samples i and i + 1 of column c
        brk = (np.diff(t) > max_gap * period_ns)[:, None] | ~v[:-1] | ~v[1:]
        i = np.searchsorted(t, grid, side="right") - 1
        i = np.where((i == n - 1) & (grid == t[-1]), n - 2, i)
        inside = (i >= 0) & (i < n - 1)
        ic = np.clip(i, 0, n - 2)
        # a grid point on a valid sample is that sample, whatever its neighbours
        on_left = (grid == t[ic])[:, None] & v[ic]
        on_right = (grid == t[ic + 1])[:, None] & v[ic + 1]
        mask = inside[:, None] & (~brk[ic] | on_left | on_right)
        span = (t[ic + 1] - t[ic]).astype(np.float64)
        frac = (grid - t[ic]) / np.where(span > 0, span, 1.0)
        lp = None
        if lowpass_hz is not None:
            sigma = gaussian_sigma(lowpass_hz) * 1e9
            lp = _Segments(t, brk, sigma, period_ns, qa, v)
        any_row = mask.any(axis=1)
        out[~any_row] = np.nan
        rows = np.flatnonzero(any_row)
        for a in range(0, len(rows), _CHUNK):
            sel = rows[a : a + _CHUNK]
            ii = ic[sel]
            q0, q1 = qa[ii], qa[ii + 1]
            ref = qslerp(q0, q1, np.broadcast_to(frac[sel][:, None], (len(sel), ncol)))
            ref = np.where(on_left[sel][..., None], q0, ref)
            ref = np.where(on_right[sel][..., None], q1, ref)
            if lp is not None:
                j, w, dt = lp.window(grid[sel], ii)
                ref = qmul(ref, qexp(_tangent_fit(ref, lp.comp, j, w, dt)))
            ref /= np.linalg.norm(ref, axis=-1, keepdims=True)
            ref = np.where(ref[..., :1] < 0, -ref, ref)
            out[sel] = np.where(mask[sel][..., None], ref, np.nan)
    else:
        out.fill(np.nan)
    if single:
        return out[:, 0], mask[:, 0]
    return out, mask


def _tangent_fit(
    ref: NDArray[np.float64],
    comp: NDArray[np.float32],
    j: NDArray[np.intp],
    w: NDArray[np.float32],
    dt: NDArray[np.float32],
) -> NDArray[np.float64]:
    """Local-linear fit of the window's rotation vectors relative to ``ref``.

    ``ref`` (G, C, 4) is the Slerp value of each grid point and column,
    ``comp`` (n, C, 4) the samples' quaternions (missing ones as identity),
    ``j`` (K, G) the window's sample indices, ``w`` (K, G, C) weights (zero
    outside the window), ``dt`` (K, G, 1) time offsets in ms. Returns the
    correction (G, C, 3), a rotation vector in radians. Window first, so the
    sums over it add contiguous planes.
    """
    aw, ax, ay, az = (ref[..., k].astype(np.float32) for k in range(4))
    b = np.take(comp, j, axis=0)  # (K, G, C, 4)
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    # conj(ref) * q: the window sample relative to the Slerp value
    rw = aw * bw + ax * bx + ay * by + az * bz
    rx = aw * bx - ax * bw - ay * bz + az * by
    ry = aw * by - ay * bw - az * bx + ax * bz
    rz = aw * bz - az * bw - ax * by + ay * bx
    s = np.sqrt(rx * rx + ry * ry + rz * rz)
    scale = np.arctan2(s, np.abs(rw))
    scale /= np.maximum(s, np.float32(1e-30))
    scale = np.copysign(scale, rw)
    scale *= 2.0 * w  # rotation vector = r * scale; weighted
    sw = w.sum(axis=0)
    wt = w * dt
    st = wt.sum(axis=0)
    stt = (wt * dt).sum(axis=0)
    den = sw * stt - st * st
    good = den > 1e-6 * np.maximum(sw * stt, np.float32(1e-30))
    den = np.where(good, den, np.float32(1.0))
    sw = np.where(sw > 0, sw, np.float32(1.0))
    sdt = scale * dt
    out = np.empty((*sw.shape, 3))
    for d, r in enumerate((rx, ry, rz)):
        sy = (scale * r).sum(axis=0)  # sum of w * y
        sty = (sdt * r).sum(axis=0)  # sum of w * dt * y
        out[..., d] = np.where(good, (stt * sy - st * sty) / den, sy / sw)
    return out


class _Segments:
    """Gap-free segments of each column, for the low-pass window.

    Breaks are rare, so each column keeps only their positions; a window
    sample belongs to the grid point's segment when it lies between the
    breaks around the grid point's left neighbour.
    """

    def __init__(
        self,
        t: NDArray[np.int64],
        brk: NDArray[np.bool_],
        sigma_ns: float,
        period_ns: float,
        qa: NDArray[np.float64],
        valid: NDArray[np.bool_],
    ) -> None:
        self.breaks = [np.flatnonzero(brk[:, c]) for c in range(brk.shape[1])]
        self.t = t
        self.sigma = sigma_ns
        k = max(int(np.ceil(3.0 * sigma_ns / max(period_ns, 1.0))), 1)
        self.offsets = np.arange(-k + 1, k + 1)
        # single precision, missing samples as identity: the window maths is
        # memory-bound, and its small rotations need no more
        comp = qa.astype(np.float32)
        if not valid.all():
            comp[~valid] = (1.0, 0.0, 0.0, 0.0)
        self.comp = comp

    def window(
        self, grid: NDArray[np.int64], i: NDArray[np.intp]
    ) -> tuple[NDArray[np.intp], NDArray[np.float32], NDArray[np.float32]]:
        """Sample indices (K, G), weights (K, G, C), time offsets (K, G, 1) in ms."""
        t = self.t
        n = len(t)
        j = np.clip(i[None, :] + self.offsets[:, None], 0, n - 1)
        dt = ((np.take(t, j) - grid[None, :]) * 1e-6).astype(np.float32)  # ms
        sig = np.float32(self.sigma * 1e-6)
        base = np.exp(np.float32(-0.5) * (dt / sig) ** 2)
        cols = len(self.breaks)
        first = np.empty((len(i), cols), dtype=np.intp)
        last = np.empty((len(i), cols), dtype=np.intp)
        for c, b in enumerate(self.breaks):
            # segment of sample i: after break b[p - 1], up to break b[p]
            p = np.searchsorted(b, i, side="left")
            first[:, c] = (
                np.where(p > 0, b[np.maximum(p - 1, 0)] + 1, 0) if len(b) else 0
            )
            last[:, c] = (
                np.where(p < len(b), b[np.minimum(p, len(b) - 1)], n - 1)
                if len(b)
                else n - 1
            )
        half = np.minimum(
            np.minimum(
                grid[:, None] - np.take(t, first), np.take(t, last) - grid[:, None]
            ),
            3.0 * self.sigma,
        )
        half = (half * 1e-6).astype(np.float32) + np.float32(1e-6)
        inside = np.abs(dt)[:, :, None] <= half[None]
        inside &= (j[:, :, None] >= first[None]) & (j[:, :, None] <= last[None])
        w = base[:, :, None] * inside
        return j, w, dt[:, :, None]


def resample_linear(
    t_ns: ArrayLike,
    values: ArrayLike,
    grid_ns: ArrayLike,
    *,
    period_ns: float,
    valid: ArrayLike | None = None,
    max_gap: float = 1.5,
    lowpass_hz: float | None = None,
    counter: ArrayLike | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Resample values on a grid by linear interpolation, optionally low-passed, gaps masked.

    Parameters
    ----------
    t_ns : array-like of int64, shape (n,)
    values : array-like of shape (n,) or (n, d)
        Positions (mm), counts... NaN rows are missing.
    grid_ns : array-like of int64, shape (m,)
    period_ns : float
        Nominal sample period, as in :func:`resample_orientation`.
    valid : array-like of bool, shape (n,), optional
        False for missing samples (NaN rows are missing anyway); the grid
        is never interpolated across a missing sample.
    max_gap : float, default=1.5
        As in :func:`resample_orientation`.
    lowpass_hz : float, optional
        As in :func:`resample_orientation`.
    counter : array-like of int, shape (n,), optional
        The samples' own counter (the HX711's): neighbours whose counters
        are not consecutive had a sample lost between them, which is a gap
        whatever the times say.

    Returns
    -------
    values_grid : ndarray of shape (m,) or (m, d)
    mask : ndarray of bool, shape (m,)

    Examples
    --------
    >>> t = np.array([0, 100, 200, 400]) * 1_000_000       # 10 Hz, one lost
    >>> v, mask = resample_linear(t, [0.0, 1.0, 2.0, 4.0], [50_000_000, 300_000_000],
    ...                           period_ns=100_000_000)
    >>> v.tolist(), mask.tolist()
    ([0.5, nan], [True, False])
    """
    va = np.asarray(values, dtype=np.float64)
    single = va.ndim == 1
    if single:
        va = va[:, None]
    n = va.shape[0]
    t, ok = _prepare(t_ns, valid, n)
    keep = ok & np.isfinite(va).all(axis=1)
    tk, vk = t[keep], va[keep]
    grid = np.asarray(grid_ns, dtype=np.int64)
    out = np.full((len(grid), va.shape[1]), np.nan)
    mask = np.zeros(len(grid), dtype=bool)
    if len(tk) >= 2:
        ck = None if counter is None else np.asarray(counter, dtype=np.int64)[keep]
        gap = _gaps(tk, max_gap * period_ns, ck)
        # a missing sample between two kept ones is a gap, whatever max_gap
        # (as resample_orientation treats it)
        gap |= np.diff(np.flatnonzero(keep)) != 1
        i, frac, okg = _brackets(tk, grid, gap)
        idx = np.flatnonzero(okg)
        sigma = None if lowpass_hz is None else gaussian_sigma(lowpass_hz) * 1e9
        for a in range(0, len(idx), _CHUNK):
            sel = idx[a : a + _CHUNK]
            f = frac[sel][:, None]
            ref = vk[i[sel]] * (1.0 - f) + vk[i[sel] + 1] * f
            if sigma is not None:
                j, w, dt = _kernel(tk, grid[sel], i[sel], sigma, period_ns, gap)
                y = (vk[j] - ref[:, None, :])[:, :, None, :]
                ref = ref + _local_linear(w[:, :, None], dt, y)[:, 0]
            out[sel] = ref
            mask[sel] = True
    if single:
        return out[:, 0], mask
    return out, mask
