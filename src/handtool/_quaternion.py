"""Vectorised (w, x, y, z) quaternion kernels: the one rotation path of handtool.

Every rotation handtool computes goes through these functions on plain
arrays: the hand model's forward and inverse kinematics
(:class:`~handtool.hand.HandModel`), the transformers' ``transform`` and
their steppers (:class:`~handtool.preprocessing.JointAngles`,
:class:`~handtool.preprocessing.QuaternionToEuler`), the simulator, the
alignment. scipy's :class:`~scipy.spatial.transform.Rotation` is the oracle
they are tested against (``tests/test_quaternion.py``), and what the public
API hands out where it returns rotations. It is not the implementation
because of its per-call and per-element overhead:

- the simulator composes and applies millions of rotations per simulated
  hour (12 IMUs at 100 Hz): a Hamilton product through ``Rotation``
  (``from_quat``, ``*``, ``as_quat``) costs about 0.5 us per element against
  0.02 us here, and the 12-sensor forward kinematics about 13 us per sample
  through ``Rotation`` against 0.5 us with these kernels
  (``python -m benchmarks simulator``);
- the alignment resamples every grid point and window sample in one call
  (rotation vectors: ``as_rotvec`` about 0.3 us per element against 0.03 us
  for :func:`qlog`);
- the real-time steppers handle one row at a time, where ``Rotation``'s
  fixed cost per call adds up: reading 15 joint angles from 12 sensors
  through ``Rotation`` took about 110 us, the JointAngles stepper about
  16 us, most of that Python; a rotation matrix is quadratic in the
  quaternion, so it and the Euler angles' terms are small products with
  constant tensors (:func:`qto_matrix`, :func:`euler_plan`).

(Figures on one core of the development machine, scipy 1.17, numpy 2.)

Conventions: quaternions are (w, x, y, z), scalar first, in arrays of shape
``(..., 4)`` that broadcast against each other; angles are radians unless a
``degrees`` flag says otherwise; a NaN quaternion gives NaN results, never a
warning. The *component* functions (``*_components``) take and return
tuples of four arrays ``(w, x, y, z)`` instead, so that loops over many
segments keep each component contiguous; both forms share one formula per
operation. Nothing here is public.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "Components",
    "axis_mul_components",
    "check_euler_seq",
    "euler_components",
    "euler_indices",
    "euler_plan",
    "is_euler_seq",
    "is_tait_bryan",
    "mul_components",
    "qaxis",
    "qcanonical",
    "qconj",
    "qexp",
    "qfrom_euler",
    "qfrom_frame",
    "qfrom_matrix",
    "qlog",
    "qmean",
    "qmul",
    "qrotate",
    "qslerp",
    "qto_euler",
    "qto_matrix",
    "rotate_components",
]

_AXIS = {"x": 0, "y": 1, "z": 2}
_CONJ = np.array([1.0, -1.0, -1.0, -1.0])

#: A quaternion as its four components (w, x, y, z): arrays of one shape, or floats.
Components = tuple[Any, Any, Any, Any]


# ------------------------------------------------------------------ products
def _product(p: Components, q: Components) -> Iterator[Any]:
    """The four components of ``p * q``, one at a time (one temporary alive)."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    yield pw * qw - px * qx - py * qy - pz * qz
    yield pw * qx + px * qw + py * qz - pz * qy
    yield pw * qy - px * qz + py * qw + pz * qx
    yield pw * qz + px * qy - py * qx + pz * qw


def mul_components(p: Components, q: Components) -> Components:
    """Hamilton product ``p * q`` of component tuples (w, x, y, z)."""
    w, x, y, z = _product(p, q)
    return (w, x, y, z)


def _split(q: NDArray[Any]) -> Components:
    return (q[..., 0], q[..., 1], q[..., 2], q[..., 3])


def qmul(p: ArrayLike, q: ArrayLike) -> NDArray[np.float64]:
    """Hamilton product ``p * q`` of (..., 4) quaternions, broadcast.

    Examples
    --------
    >>> qmul([0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0])  # i * j = k
    array([0., 0., 0., 1.])
    """
    p = np.asarray(p)
    q = np.asarray(q)
    out = np.empty(np.broadcast_shapes(p.shape, q.shape))
    for k, c in enumerate(_product(_split(p), _split(q))):
        out[..., k] = c
    return out


def qconj(q: ArrayLike) -> NDArray[np.float64]:
    """Conjugate: the inverse of a unit quaternion."""
    return np.asarray(q) * _CONJ


def qcanonical(q: ArrayLike) -> NDArray[np.float64]:
    """The sign of each quaternion (``q`` or ``-q``) with ``w > 0``.

    With ``w == 0`` the first non-zero of x, y, z is made positive, so the
    representative is unique.
    """
    q = np.asarray(q, dtype=np.float64)
    w = q[..., 0]
    flip = w < 0.0
    tie = w == 0.0
    if np.any(tie):
        vector = q[..., 1:]
        first = np.argmax(vector != 0.0, axis=-1)
        lead = np.take_along_axis(vector, first[..., None], axis=-1)[..., 0]
        flip = flip | (tie & (lead < 0.0))
    return np.where(flip[..., None], -q, q)


def _rotated(q: Components, v: tuple[Any, Any, Any]) -> Iterator[Any]:
    """The three components of ``v`` rotated by ``q``, one at a time."""
    w, x, y, z = q
    vx, vy, vz = v
    # v + 2 w (u x v) + 2 u x (u x v), written out by components.
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    yield vx + w * tx + (y * tz - z * ty)
    yield vy + w * ty + (z * tx - x * tz)
    yield vz + w * tz + (x * ty - y * tx)


def rotate_components(q: Components, v: tuple[Any, Any, Any]) -> tuple[Any, Any, Any]:
    """Vector ``v`` (x, y, z) rotated by unit quaternion ``q``, by components."""
    x, y, z = _rotated(q, v)
    return (x, y, z)


def qrotate(q: ArrayLike, v: ArrayLike) -> NDArray[np.float64]:
    """Vectors ``v`` (..., 3) rotated by unit quaternions ``q`` (..., 4)."""
    q = np.asarray(q, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    out = np.empty((*np.broadcast_shapes(q.shape[:-1], v.shape[:-1]), 3))
    for k, c in enumerate(_rotated(_split(q), (v[..., 0], v[..., 1], v[..., 2]))):
        out[..., k] = c
    return out


# ------------------------------------------------------------ axis and Euler
def qaxis(axis: str, angle_rad: ArrayLike) -> NDArray[np.float64]:
    """Rotations by ``angle_rad`` about one coordinate axis (``'x'|'y'|'z'``)."""
    half = 0.5 * np.asarray(angle_rad, dtype=np.float64)
    out = np.zeros((*half.shape, 4))
    out[..., 0] = np.cos(half)
    out[..., 1 + _AXIS[axis.lower()]] = np.sin(half)
    return out


def axis_mul_components(
    q: Components | None, axis: str, c: Any, s: Any, *, right: bool
) -> Components:
    """``q * e`` (``right``) or ``e * q`` for the axis rotation ``e = (c, s * axis)``.

    ``c`` and ``s`` are the cosine and sine of half the angle; ``q=None``
    stands for the identity. Cheaper than :func:`mul_components` because
    two of ``e``'s components are zero.
    """
    if q is None:
        z = np.zeros_like(c)
        comps = [z, z, z]
        comps[_AXIS[axis]] = s
        return (c, comps[0], comps[1], comps[2])
    w, x, y, zz = q
    k = _AXIS[axis]
    # e = (c, s * unit_k); the cross term flips sign between q*e and e*q.
    sign = 1.0 if right else -1.0
    if k == 0:
        return (
            w * c - x * s,
            x * c + w * s,
            y * c + sign * zz * s,
            zz * c - sign * y * s,
        )
    if k == 1:
        return (
            w * c - y * s,
            x * c - sign * zz * s,
            y * c + w * s,
            zz * c + sign * x * s,
        )
    return (w * c - zz * s, x * c + sign * y * s, y * c - sign * x * s, zz * c + w * s)


def euler_components(
    seq: str, angles_rad: list[NDArray[np.float64] | None], n: int
) -> Components:
    """Quaternions of Euler angles, one (n,) array (or ``None`` for 0) per axis.

    scipy's ``seq`` rules: upper case is intrinsic (``R = R_a R_b R_c``),
    lower case extrinsic (``R = R_c R_b R_a``).
    """
    intrinsic = seq.isupper()
    q = None
    for axis, col in zip(seq.lower(), angles_rad, strict=True):
        if col is None:
            continue
        half = 0.5 * col
        q = axis_mul_components(q, axis, np.cos(half), np.sin(half), right=intrinsic)
    if q is None:
        one, zero = np.ones(n), np.zeros(n)
        return (one, zero, zero, zero)
    return q


def qfrom_euler(seq: str, angles_rad: ArrayLike) -> NDArray[np.float64]:
    """Quaternions (n, 4) of Euler angles (n, 3), radians, as ``Rotation.from_euler``.

    All-zero columns are skipped.
    """
    a = np.asarray(angles_rad, dtype=np.float64)
    cols = [a[:, k] if np.any(a[:, k]) else None for k in range(3)]
    return np.stack(euler_components(seq, cols, a.shape[0]), axis=-1)


# ----------------------------------------------------- exp, log, slerp, angle
def qexp(rotvec: ArrayLike) -> NDArray[np.float64]:
    """Unit quaternions of rotation vectors (radians), as ``Rotation.from_rotvec``."""
    r = np.asarray(rotvec)
    # linalg.norm, not einsum: its rounding is what the simulated data were made with
    angle = np.linalg.norm(r, axis=-1)
    half = 0.5 * angle
    # sin(a/2)/a is 1/2 to double precision below 1e-8
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(angle > 1e-8, np.sin(half) / np.where(angle > 0, angle, 1.0), 0.5)
    out = np.empty((*r.shape[:-1], 4))
    out[..., 0] = np.cos(half)
    out[..., 1:] = r * k[..., None]
    return out


def qlog(q: ArrayLike) -> NDArray[np.float64]:
    """Rotation vectors (axis times angle, radians) of unit quaternions.

    The shorter of ``q`` and ``-q`` is used, so the angle is in [0, pi].
    """
    q = np.asarray(q)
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


def qslerp(a: ArrayLike, b: ArrayLike, frac: ArrayLike) -> NDArray[np.float64]:
    """Spherical linear interpolation from ``a`` (frac 0) to ``b`` (frac 1).

    Takes the short way (``b`` or ``-b``), like scipy's Slerp.
    """
    rel = qmul(qconj(a), b)
    return qmul(a, qexp(qlog(rel) * np.asarray(frac)[..., None]))


def qmean(q: ArrayLike) -> NDArray[np.float64]:
    """The mean rotation of quaternions (n, 4), as scipy's ``Rotation.mean``.

    The eigenvector of the largest eigenvalue of ``sum(q q^T)`` (Markley et
    al., 2007), so ``q`` and ``-q`` count alike; canonical (w >= 0).
    """
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    _, vectors = np.linalg.eigh(q.T @ q)
    return qcanonical(vectors[:, -1])


# ------------------------------------------------------------------ matrices
def qfrom_matrix(m: ArrayLike) -> NDArray[np.float64]:
    """Quaternions of rotation matrices (..., 3, 3), with ``w >= 0``."""
    m = np.asarray(m, dtype=np.float64)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    # The four candidates 4*q_k^2; take the largest for stability (Shepperd).
    cand = np.stack(
        [
            1 + m00 + m11 + m22,
            1 + m00 - m11 - m22,
            1 - m00 + m11 - m22,
            1 - m00 - m11 + m22,
        ],
        axis=-1,
    )
    k = np.argmax(cand, axis=-1)
    r = 0.5 * np.sqrt(
        np.maximum(np.take_along_axis(cand, k[..., None], -1)[..., 0], 1e-300)
    )
    f = 0.25 / r
    d21 = (m[..., 2, 1] - m[..., 1, 2]) * f
    d02 = (m[..., 0, 2] - m[..., 2, 0]) * f
    d10 = (m[..., 1, 0] - m[..., 0, 1]) * f
    s01 = (m[..., 0, 1] + m[..., 1, 0]) * f
    s02 = (m[..., 0, 2] + m[..., 2, 0]) * f
    s12 = (m[..., 1, 2] + m[..., 2, 1]) * f
    cases = np.stack(
        [
            np.stack([r, d21, d02, d10], axis=-1),
            np.stack([d21, r, s01, s02], axis=-1),
            np.stack([d02, s01, r, s12], axis=-1),
            np.stack([d10, s02, s12, r], axis=-1),
        ],
        axis=-2,
    )
    out = np.take_along_axis(cases, k[..., None, None], axis=-2)[..., 0, :]
    return qcanonical(out)


def qfrom_frame(x_axis: ArrayLike, z_hint: ArrayLike) -> NDArray[np.float64]:
    """Rotation whose x axis is ``x_axis`` and whose z axis leans on ``z_hint``.

    Both are (..., 3) and need not be unit length; ``z_hint`` is made
    orthogonal to ``x_axis``. Returns the quaternion of the frame [x, y, z]
    as columns (frame to parent).
    """
    x = np.asarray(x_axis, dtype=np.float64)
    x = x / np.linalg.norm(x, axis=-1, keepdims=True)
    z = np.asarray(z_hint, dtype=np.float64)
    z = z - np.sum(z * x, axis=-1, keepdims=True) * x
    z = z / np.linalg.norm(z, axis=-1, keepdims=True)
    y = np.cross(z, x)
    return qfrom_matrix(np.stack([x, y, z], axis=-1))


def _matrix_tensor() -> NDArray[np.float64]:
    """M with ``R(q)[a, b] = q @ M[a, b] @ q`` for unit q."""
    m = np.zeros((3, 3, 4, 4))
    w, x, y, z = range(4)

    def put(a: int, b: int, i: int, j: int, v: float) -> None:  # symmetric form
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


def qto_matrix(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation matrices (n, 3, 3) of (n, 4) unit quaternions.

    Quadratic in ``q``: a non-unit ``q`` gives ``|q|**2`` times the matrix.
    """
    return np.einsum("ni,abij,nj->nab", q, _MATRIX_TENSOR, q)


def is_tait_bryan(seq: str) -> bool:
    """Whether ``seq`` names three different axes (no proper Euler angles)."""
    return len(set(seq.lower())) == 3


def euler_indices(seq: str) -> tuple[NDArray[np.intp], float, bool]:
    """Flat matrix indices, parity and order of a Tait-Bryan sequence, for :func:`euler_plan`."""
    if not is_tait_bryan(seq):
        raise ValueError(
            f"seq={seq!r} is not a Tait-Bryan sequence; name three different "
            "axes (e.g. 'xyz' or 'ZYX'), or use qto_euler."
        )
    intrinsic = seq.isupper()
    axes = seq.lower()[::-1] if intrinsic else seq.lower()
    # intrinsic ABC == extrinsic cba with the angles reversed
    i, j, k = (_AXIS[c] for c in axes)
    parity = 1.0 if (j - i) % 3 == 1 else -1.0
    flat = np.array([3 * k + j, 3 * k + k, 3 * k + i, 3 * j + i, 3 * i + i])
    return flat, parity, intrinsic


def is_euler_seq(seq: object) -> bool:
    """Whether ``seq`` is an Euler sequence in scipy's notation.

    Three axes from ``"xyz"`` (extrinsic) or ``"XYZ"`` (intrinsic), no two
    neighbours equal: Tait-Bryan (``"xyz"``) or proper Euler (``"ZXZ"``).
    """
    return (
        isinstance(seq, str)
        and len(seq) == 3
        and (set(seq) <= set("xyz") or set(seq) <= set("XYZ"))
        and seq[0] != seq[1]
        and seq[1] != seq[2]
    )


def check_euler_seq(seq: object) -> str:
    """``seq`` if :func:`is_euler_seq`, else a ValueError that says what to give."""
    if not is_euler_seq(seq):
        raise ValueError(
            f"seq={seq!r} is not an Euler sequence; use three axes from 'xyz' "
            "(extrinsic) or 'XYZ' (intrinsic), no two neighbours equal."
        )
    return str(seq)


def qto_euler(q: ArrayLike, seq: str, *, degrees: bool = True) -> NDArray[np.float64]:
    """Euler angles (..., 3) of (w, x, y, z) quaternions, exactly as scipy's ``as_euler``.

    Any sequence scipy takes (Tait-Bryan and proper Euler, intrinsic upper
    case, extrinsic lower case); ``q`` need not be unit length (every term is
    a ratio). The direct method of Bernardes & Viollet (2022), which scipy's
    ``Rotation.as_euler`` uses, with its choice at gimbal lock (the third
    angle zero); angles in [-180, 180). NaN rows give NaN.
    """
    q = np.asarray(q, dtype=np.float64)
    check_euler_seq(seq)
    extrinsic = seq.islower()
    i, j, k = (_AXIS[c] for c in (seq.lower() if extrinsic else seq.lower()[::-1]))
    symmetric = i == k
    if symmetric:
        k = 3 - i - j
    sign = (i - j) * (j - k) * (k - i) // 2
    w, qi, qj, qk = q[..., 0], q[..., 1 + i], q[..., 1 + j], q[..., 1 + k]
    if symmetric:
        a, b, c, d = w, qi, qj, qk * sign
    else:
        a, b, c, d = w - qj, qi + qk * sign, qj + w, qk * sign - qi
    half_sum = np.arctan2(b, a)
    half_diff = np.arctan2(d, c)
    out = np.zeros((*q.shape[:-1], 3))
    out[..., 1] = 2.0 * np.arctan2(np.hypot(c, d), np.hypot(a, b))
    lock_zero = np.abs(out[..., 1]) <= 1e-7
    regular = ~(lock_zero | (np.abs(out[..., 1] - np.pi) <= 1e-7))
    first, third = (0, 2) if extrinsic else (2, 0)
    out[..., 0] = np.where(
        lock_zero, 2.0 * half_sum, (-2.0 if extrinsic else 2.0) * half_diff
    )
    out[..., first] = np.where(regular, half_sum - half_diff, out[..., first])
    last = np.where(regular, half_sum + half_diff, out[..., third])
    if not symmetric:
        last = last * sign
        out[..., 1] -= np.pi / 2
    out[..., third] = last
    out = (out + np.pi) % (2 * np.pi) - np.pi
    return np.degrees(out) if degrees else out


def euler_plan(seq: str) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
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
