"""Vectorised (w, x, y, z) quaternion maths for the resampler's hot loops.

scipy's Rotation is the reference everywhere else; these few functions work
on plain arrays of any leading shape so that one call handles every grid
point and window sample at once. Tested against scipy in the test suite.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

_CONJ = np.array([1.0, -1.0, -1.0, -1.0])


def qmul(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Hamilton product ``a * b`` of (w, x, y, z) quaternions (broadcasting)."""
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = aw * bw - ax * bx - ay * by - az * bz
    out[..., 1] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 2] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 3] = aw * bz + ax * by - ay * bx + az * bw
    return out


def qconj(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """Conjugate (the inverse of a unit quaternion)."""
    return q * _CONJ


def qlog(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation vector (axis times angle, radians) of unit quaternions.

    The shorter of ``q`` and ``-q`` is used, so the angle is in [0, pi].
    """
    w = q[..., 0]
    v = q[..., 1:]
    sign = np.where(w < 0.0, -1.0, 1.0)
    w = w * sign
    s = np.sqrt(np.einsum("...i,...i->...", v, v))
    angle = 2.0 * np.arctan2(s, w)
    # angle / s -> 2 / w as s -> 0 (first order), exact enough below 1e-8
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(
            s > 1e-8, angle / np.where(s > 0, s, 1.0), 2.0 / np.maximum(w, 1e-300)
        )
    return v * (sign * scale)[..., None]


def qexp(r: NDArray[np.float64]) -> NDArray[np.float64]:
    """Unit quaternion of rotation vectors (inverse of :func:`qlog`)."""
    angle = np.sqrt(np.einsum("...i,...i->...", r, r))
    half = 0.5 * angle
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(angle > 1e-8, np.sin(half) / np.where(angle > 0, angle, 1.0), 0.5)
    out = np.empty((*r.shape[:-1], 4))
    out[..., 0] = np.cos(half)
    out[..., 1:] = r * k[..., None]
    return out


def qslerp(
    a: NDArray[np.float64], b: NDArray[np.float64], frac: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Spherical linear interpolation from ``a`` (frac 0) to ``b`` (frac 1).

    Takes the short way (``b`` or ``-b``), like scipy's Slerp.
    """
    rel = qmul(qconj(a), b)
    return qmul(a, qexp(qlog(rel) * np.asarray(frac)[..., None]))


def qangle(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Geodesic angle between rotations, radians in [0, pi]."""
    rel = qmul(qconj(a), b)
    v = np.sqrt(np.einsum("...i,...i->...", rel[..., 1:], rel[..., 1:]))
    return 2.0 * np.arctan2(v, np.abs(rel[..., 0]))


def qcanonical(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """The sign of each quaternion with ``w >= 0``."""
    return np.where(q[..., :1] < 0.0, -q, q)
