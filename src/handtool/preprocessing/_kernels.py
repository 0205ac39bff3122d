"""Single-sample quaternion kernels for the real-time steppers.

scipy's Rotation is the reference implementation and is used everywhere
else; for one row its per-call overhead (about 90 us to read 15 joint angles
from 12 sensors) eats most of a 50 Hz loop's compute budget once a whole
Pipeline runs per frame. The few lines here compute the same numbers (tested
against scipy) with a handful of numpy calls: a quaternion product is
bilinear and a rotation matrix quadratic in the quaternion, so both are one
``einsum`` against constant tensors.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "PRODUCT_TENSOR",
    "euler_from_matrices",
    "euler_indices",
    "euler_plan",
    "is_tait_bryan",
    "quaternion_multiply",
    "rotation_matrices",
]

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


def _product_tensor() -> NDArray:
    """T with ``(a * b)_i = sum_kj a_k T[k, i, j] b_j``."""
    eye = np.eye(4)
    return np.stack(
        [
            np.stack([quaternion_multiply(eye[k], eye[j]) for j in range(4)], axis=1)
            for k in range(4)
        ]
    )


#: ``np.einsum("k,kij,j->i", a, PRODUCT_TENSOR, b)`` is the product ``a * b``.
PRODUCT_TENSOR = _product_tensor()


def _matrix_tensor() -> NDArray:
    """M with ``R(q)[a, b] = q @ M[a, b] @ q`` for unit w-first q."""
    m = np.zeros((3, 3, 4, 4))
    w, x, y, z = range(4)

    def put(a, b, i, j, v):  # symmetric quadratic form
        m[a, b, i, j] += v / 2
        m[a, b, j, i] += v / 2

    for a, signs in enumerate(([1, 1, -1, -1], [1, -1, 1, -1], [1, -1, -1, 1])):
        for i, s in enumerate(signs):
            m[a, a, i, i] = s
    put(0, 1, x, y, 2), put(0, 1, w, z, -2)
    put(0, 2, x, z, 2), put(0, 2, w, y, 2)
    put(1, 0, x, y, 2), put(1, 0, w, z, 2)
    put(1, 2, y, z, 2), put(1, 2, w, x, -2)
    put(2, 0, x, z, 2), put(2, 0, w, y, -2)
    put(2, 1, y, z, 2), put(2, 1, w, x, 2)
    return m


_MATRIX_TENSOR = _matrix_tensor()


def rotation_matrices(q: NDArray) -> NDArray:
    """Rotation matrices (n, 3, 3) of (n, 4) unit w-first quaternions."""
    return np.einsum("ni,abij,nj->nab", q, _MATRIX_TENSOR, q)


def is_tait_bryan(seq: str) -> bool:
    """Whether ``seq`` names three different axes (no proper Euler angles)."""
    return len(set(seq.lower())) == 3


def euler_indices(seq: str) -> tuple[NDArray, float, bool]:
    """Flat matrix indices, parity and order for :func:`euler_from_matrices`."""
    if not is_tait_bryan(seq):
        raise ValueError(f"seq={seq!r} is not a Tait-Bryan sequence.")
    intrinsic = seq.isupper()
    axes = seq.lower()[::-1] if intrinsic else seq.lower()
    # intrinsic ABC == extrinsic cba with the angles reversed
    i, j, k = (_AXIS[c] for c in axes)
    parity = 1.0 if (j - i) % 3 == 1 else -1.0
    flat = np.array([3 * k + j, 3 * k + k, 3 * k + i, 3 * j + i, 3 * i + i])
    return flat, parity, intrinsic


def euler_from_matrices(
    matrices: NDArray, seq: str, *, degrees: bool = True
) -> NDArray:
    """Tait-Bryan angles (n, 3) of rotation matrices (n, 3, 3), as scipy's ``as_euler``.

    Proper Euler sequences (``"ZXZ"``...) are not supported; callers fall
    back to scipy for them. Near gimbal lock (middle angle +-90 deg) the
    split between first and last angle differs from scipy's choice.
    """
    flat, parity, intrinsic = euler_indices(seq)
    e = matrices.reshape(-1, 9)[:, flat]
    first = np.arctan2(parity * e[:, 0], e[:, 1])
    middle = np.arcsin(np.clip(-parity * e[:, 2], -1.0, 1.0))
    last = np.arctan2(parity * e[:, 3], e[:, 4])
    angles = np.stack(
        [last, middle, first] if intrinsic else [first, middle, last], axis=-1
    )
    return np.degrees(angles) if degrees else angles


def euler_plan(seq: str) -> tuple[NDArray, NDArray]:
    """Constants to read Tait-Bryan angles straight from quaternions with two products.

    Returns ``(m, columns)``: for quaternions ``q`` (n, 4), not necessarily
    unit, ``e = ((q @ m).reshape(n, 5, 4) * q[:, None, :]).sum(-1)`` holds
    the quadratic forms ``[num_first, num_last, den_first, den_last, mid]``
    (parity folded in); then ``atan2(e[:, :2], e[:, 2:4])`` are the outer
    angles and ``asin(e[:, 4] / |q|^2)`` the middle one. ``columns[k]`` is
    where Euler component ``k`` sits in ``[outer0, outer1, middle]``.
    """
    flat, parity, intrinsic = euler_indices(seq)
    order = flat[[0, 3, 1, 4, 2]]  # num_first, num_last, den_first, den_last, ki
    sign = np.array([parity, parity, 1.0, 1.0, -parity])
    m = sign[:, None, None] * _MATRIX_TENSOR.reshape(9, 4, 4)[order]
    columns = np.array([1, 2, 0]) if intrinsic else np.array([0, 2, 1])
    return m.transpose(1, 0, 2).reshape(4, 20), columns


def euler_from_quaternions(q: NDArray, seq: str, *, degrees: bool = True) -> NDArray:
    """Tait-Bryan angles (n, 3) of (n, 4) unit w-first quaternions."""
    return euler_from_matrices(
        rotation_matrices(np.asarray(q).reshape(-1, 4)), seq, degrees=degrees
    )
