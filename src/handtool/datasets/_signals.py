"""Smooth random signals that can be read at any instant.

The simulator describes every slow quantity (motor synergies, task blends,
rhythm phases, forearm pose, grip slip, tremor envelopes) as a uniform cubic
B-spline whose control points are filtered Gaussian noise. A spline is C2
smooth, costs a few multiply-adds per channel to evaluate, and can be read at
each device's own sample instants, so no device is resampled from another's
grid. Nothing here is public.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

_CHUNK = 1 << 16


class UniformSpline:
    """Uniform cubic B-spline over control points ``coef`` (m, channels).

    Control point ``k`` sits at ``t0 + (k - 1) * h``; the curve is defined on
    ``[t0, t0 + (m - 3) * h]`` and clamped (held) outside it.
    """

    def __init__(self, coef: ArrayLike, h: float, t0: float = 0.0) -> None:
        c = np.asarray(coef, dtype=np.float64)
        if c.ndim == 1:
            c = c[:, None]
        if c.shape[0] < 4:
            raise ValueError("a cubic B-spline needs at least 4 control points.")
        self.coef = c
        self.h = float(h)
        self.t0 = float(t0)

    @property
    def t_end(self) -> float:
        return self.t0 + (self.coef.shape[0] - 3) * self.h

    def __call__(
        self, t: ArrayLike, channels: slice | None = None
    ) -> NDArray[np.float64]:
        t = np.asarray(t, dtype=np.float64)
        coef = self.coef if channels is None else self.coef[:, channels]
        out = np.empty((t.shape[0], coef.shape[1]))
        last = self.coef.shape[0] - 4
        for lo in range(0, t.shape[0], _CHUNK):
            x = (t[lo : lo + _CHUNK] - self.t0) / self.h
            i = np.clip(np.floor(x).astype(np.int64), 0, last)
            u = np.clip(x - i, 0.0, 1.0)[:, None]
            u2 = u * u
            u3 = u2 * u
            b0 = (1.0 - u) ** 3 / 6.0
            b1 = (3.0 * u3 - 6.0 * u2 + 4.0) / 6.0
            b2 = (-3.0 * u3 + 3.0 * u2 + 3.0 * u + 1.0) / 6.0
            b3 = u3 / 6.0
            out[lo : lo + _CHUNK] = (
                b0 * coef[i] + b1 * coef[i + 1] + b2 * coef[i + 2] + b3 * coef[i + 3]
            )
        return out

    def derivative(self, t: ArrayLike) -> NDArray[np.float64]:
        """First derivative with respect to time."""
        t = np.asarray(t, dtype=np.float64)
        x = (t - self.t0) / self.h
        last = self.coef.shape[0] - 4
        i = np.clip(np.floor(x).astype(np.int64), 0, last)
        u = np.clip(x - i, 0.0, 1.0)[:, None]
        c = self.coef
        d0 = -0.5 * (1.0 - u) ** 2
        d1 = 1.5 * u * u - 2.0 * u
        d2 = -1.5 * u * u + u + 0.5
        d3 = 0.5 * u * u
        return (d0 * c[i] + d1 * c[i + 1] + d2 * c[i + 2] + d3 * c[i + 3]) / self.h


def n_control_points(duration_s: float, h: float) -> int:
    """Control points needed to cover ``[0, duration_s]`` with spacing ``h``."""
    return int(np.ceil(max(duration_s, h) / h)) + 4


def lowpass_noise(
    rng: np.random.Generator,
    n: int,
    channels: int,
    *,
    rate: float,
    cutoff_hz: float | NDArray[np.float64],
    order: int = 2,
) -> NDArray[np.float64]:
    """Stationary Gaussian noise with unit variance, low-passed at ``cutoff_hz``.

    A Butterworth filter runs causally over white noise with a warm-up of
    several time constants that is then discarded, and the result is divided
    by the filter's theoretical output standard deviation, so even a short
    stretch is stationary with unit variance (not normalised after the fact).

    Parameters
    ----------
    rng : numpy Generator
    n, channels : int
        Output shape (n, channels).
    rate : float
        Sample rate of the output, Hz.
    cutoff_hz : float or array of shape (channels,)
        -3 dB frequency per channel (each channel may differ).
    """
    from scipy import signal  # half a second to import: only when simulating

    cut = np.broadcast_to(np.asarray(cutoff_hz, dtype=np.float64), (channels,))
    out = np.empty((n, channels))
    # Channels with the same cutoff share one filter call.
    for value in np.unique(cut):
        cols = np.flatnonzero(cut == value)
        wn = min(float(value) / (0.5 * rate), 0.99)
        sos = signal.butter(order, wn, output="sos")
        warm = int(np.ceil(5.0 * rate / max(float(value), 1e-3)))
        warm = min(warm, 50_000)
        white = rng.standard_normal((n + warm, cols.size))
        filtered = signal.sosfilt(sos, white, axis=0)[warm:]
        impulse = signal.sosfilt(sos, np.r_[1.0, np.zeros(max(warm, 4096) - 1)])
        out[:, cols] = filtered / np.sqrt(np.sum(impulse**2))
    return out


def chunks(n: int, size: int = 8192):
    """``(lo, hi)`` index ranges covering ``range(n)`` in cache-sized pieces."""
    for lo in range(0, n, size):
        yield lo, min(n, lo + size)


def smoothstep(x: ArrayLike) -> NDArray[np.float64]:
    """C1 ramp from 0 (x <= 0) to 1 (x >= 1)."""
    x = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def soft_clip(
    x: NDArray[np.float64],
    lo: NDArray[np.float64],
    hi: NDArray[np.float64],
    margin: float = 0.15,
) -> NDArray[np.float64]:
    """Identity inside ``[lo + m, hi - m]``, smooth saturation towards the bounds.

    ``m`` is ``margin`` times the range. The output stays strictly inside
    ``(lo, hi)`` and is continuously differentiable.
    """
    out = np.array(x, dtype=np.float64, copy=True)
    m = np.broadcast_to(margin * (np.asarray(hi) - np.asarray(lo)), out.shape)
    a = np.broadcast_to(np.asarray(lo) + m, out.shape)
    b = np.broadcast_to(np.asarray(hi) - m, out.shape)
    # Only the few values near the bounds need the (costly) tanh.
    below = out < a
    if below.any():
        out[below] = a[below] - m[below] * np.tanh((a[below] - out[below]) / m[below])
    above = out > b
    if above.any():
        out[above] = b[above] + m[above] * np.tanh((out[above] - b[above]) / m[above])
    return out
