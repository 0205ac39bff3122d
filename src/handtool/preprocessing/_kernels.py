"""Single-sample quaternion kernels for the real-time steppers.

scipy's Rotation is the reference implementation and is used everywhere else;
for one row its per-call overhead (about 90 us to read 15 joint angles from
12 sensors) eats most of a 50 Hz loop's compute budget once a whole Pipeline
runs per frame. These few lines of numpy compute the same numbers (tested
against scipy to 1e-9) in a fraction of that.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["euler_from_quaternions", "quaternion_multiply"]

_AXIS = {"x": 0, "y": 1, "z": 2}


def quaternion_multiply(a: NDArray, b: NDArray, out: NDArray | None = None) -> NDArray:
    """Hamilton product ``a * b`` of (..., 4) w-first quaternions."""
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    if out is None:
        out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = aw * bw - ax * bx - ay * by - az * bz
    out[..., 1] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 2] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 3] = aw * bz + ax * by - ay * bx + az * bw
    return out


def is_tait_bryan(seq: str) -> bool:
    """Whether ``seq`` names three different axes (no proper Euler angles)."""
    return len(set(seq.lower())) == 3


def euler_from_quaternions(q: NDArray, seq: str, *, degrees: bool = True) -> NDArray:
    """Tait-Bryan angles of (..., 4) unit w-first quaternions, as scipy's ``as_euler``.

    Only sequences of three different axes are supported; callers fall back
    to scipy for proper Euler sequences such as ``"ZXZ"``.
    """
    if not is_tait_bryan(seq):
        raise ValueError(f"seq={seq!r} is not a Tait-Bryan sequence.")
    intrinsic = seq.isupper()
    axes = seq.lower()
    if intrinsic:  # intrinsic ABC == extrinsic cba with the angles reversed
        axes = axes[::-1]
    i, j, k = (_AXIS[c] for c in axes)
    parity = 1.0 if (j - i) % 3 == 1 else -1.0
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    # Only the five rotation-matrix entries the decomposition needs.
    r_ki, r_kj, r_kk = (_ENTRY[k][c](w, x, y, z) for c in (i, j, k))
    r_ji, r_ii = _ENTRY[j][i](w, x, y, z), _ENTRY[i][i](w, x, y, z)
    first = np.arctan2(parity * r_kj, r_kk)
    middle = np.arcsin(np.clip(-parity * r_ki, -1.0, 1.0))
    last = np.arctan2(parity * r_ji, r_ii)
    angles = (
        np.stack([last, middle, first], axis=-1)
        if intrinsic
        else np.stack([first, middle, last], axis=-1)
    )
    return np.degrees(angles) if degrees else angles


# Rotation-matrix entries of a unit quaternion, by (row, column).
_ENTRY = (
    (
        lambda w, x, y, z: 1.0 - 2.0 * (y * y + z * z),
        lambda w, x, y, z: 2.0 * (x * y - w * z),
        lambda w, x, y, z: 2.0 * (x * z + w * y),
    ),
    (
        lambda w, x, y, z: 2.0 * (x * y + w * z),
        lambda w, x, y, z: 1.0 - 2.0 * (x * x + z * z),
        lambda w, x, y, z: 2.0 * (y * z - w * x),
    ),
    (
        lambda w, x, y, z: 2.0 * (x * z - w * y),
        lambda w, x, y, z: 2.0 * (y * z + w * x),
        lambda w, x, y, z: 1.0 - 2.0 * (x * x + y * y),
    ),
)
