"""Vectorised quaternion arithmetic for the simulator's hot loops.

scipy's :class:`~scipy.spatial.transform.Rotation` is the reference for every
rotation in handtool, but composing and applying stacks of a few hundred
thousand rotations through it costs about a microsecond per element (scipy
1.17), which is too slow to synthesise an hour of 12-IMU data in seconds.
These helpers do the same few operations on plain ``(..., 4)`` arrays,
(w, x, y, z) scalar first, with numpy broadcasting; the tests check each one
against scipy. Nothing here is public.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from ..hand import HandModel

_AXIS = {"x": 0, "y": 1, "z": 2}


def qmul(p: ArrayLike, q: ArrayLike) -> NDArray[np.float64]:
    """Hamilton product ``p * q`` of (w, x, y, z) quaternions, broadcast."""
    p = np.asarray(p, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    pw, px, py, pz = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qw, qx, qy, qz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    shape = np.broadcast_shapes(p.shape, q.shape)
    out = np.empty(shape, dtype=np.float64)
    out[..., 0] = pw * qw - px * qx - py * qy - pz * qz
    out[..., 1] = pw * qx + px * qw + py * qz - pz * qy
    out[..., 2] = pw * qy - px * qz + py * qw + pz * qx
    out[..., 3] = pw * qz + px * qy - py * qx + pz * qw
    return out


def qconj(q: ArrayLike) -> NDArray[np.float64]:
    """Conjugate (the inverse of a unit quaternion)."""
    out = np.array(q, dtype=np.float64, copy=True)
    out[..., 1:] *= -1.0
    return out


def qrotate(q: ArrayLike, v: ArrayLike) -> NDArray[np.float64]:
    """Rotate vectors ``v`` (..., 3) by unit quaternions ``q`` (..., 4)."""
    q = np.asarray(q, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    # v + 2 w (u x v) + 2 u x (u x v), written out by components.
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    out = np.empty((*np.broadcast_shapes(q.shape[:-1], v.shape[:-1]), 3))
    out[..., 0] = vx + w * tx + (y * tz - z * ty)
    out[..., 1] = vy + w * ty + (z * tx - x * tz)
    out[..., 2] = vz + w * tz + (x * ty - y * tx)
    return out


def qaxis(axis: str, angle_rad: ArrayLike) -> NDArray[np.float64]:
    """Rotations by ``angle_rad`` about one coordinate axis (``'x'|'y'|'z'``)."""
    half = 0.5 * np.asarray(angle_rad, dtype=np.float64)
    out = np.zeros((*half.shape, 4))
    out[..., 0] = np.cos(half)
    out[..., 1 + _AXIS[axis.lower()]] = np.sin(half)
    return out


def qexp(rotvec: ArrayLike) -> NDArray[np.float64]:
    """Quaternions from rotation vectors (radians), as ``Rotation.from_rotvec``."""
    v = np.asarray(rotvec, dtype=np.float64)
    angle = np.linalg.norm(v, axis=-1, keepdims=True)
    small = angle < 1e-8
    # sin(a/2)/a with its Taylor series near zero.
    scale = np.where(
        small, 0.5 - angle**2 / 48.0, np.sin(0.5 * angle) / np.where(small, 1.0, angle)
    )
    out = np.empty((*v.shape[:-1], 4))
    out[..., :1] = np.cos(0.5 * angle)
    out[..., 1:] = v * scale
    return out


def qlog(q: ArrayLike) -> NDArray[np.float64]:
    """Rotation vectors (radians) of unit quaternions; the short way round."""
    q = np.asarray(q, dtype=np.float64)
    q = np.where(q[..., :1] < 0.0, -q, q)
    s = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., :1])
    small = s < 1e-12
    scale = np.where(small, 2.0, angle / np.where(small, 1.0, s))
    return q[..., 1:] * scale


def qcanonical(q: ArrayLike) -> NDArray[np.float64]:
    """Sign-flip each quaternion so that ``w >= 0``."""
    q = np.asarray(q, dtype=np.float64)
    return np.where(q[..., :1] < 0.0, -q, q)


def qfrom_frame(x_axis: ArrayLike, z_hint: ArrayLike) -> NDArray[np.float64]:
    """Rotation whose x axis is ``x_axis`` and whose z axis leans on ``z_hint``.

    Both are (..., 3) and need not be unit length; ``z_hint`` is made
    orthogonal to ``x_axis``. Returns the (w, x, y, z) quaternion of the
    frame [x, y, z] as columns (frame to parent).
    """
    x = np.asarray(x_axis, dtype=np.float64)
    x = x / np.linalg.norm(x, axis=-1, keepdims=True)
    z = np.asarray(z_hint, dtype=np.float64)
    z = z - np.sum(z * x, axis=-1, keepdims=True) * x
    z = z / np.linalg.norm(z, axis=-1, keepdims=True)
    y = np.cross(z, x)
    return matrix_to_quat(np.stack([x, y, z], axis=-1))


def matrix_to_quat(m: ArrayLike) -> NDArray[np.float64]:
    """(w, x, y, z) quaternions of rotation matrices (..., 3, 3), w >= 0."""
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


def _elementary(
    q: tuple[NDArray[np.float64], ...] | None,
    axis: str,
    c: NDArray[np.float64],
    s: NDArray[np.float64],
    *,
    right: bool,
) -> tuple[NDArray[np.float64], ...]:
    """``q * e`` (``right``) or ``e * q`` for ``e`` = (c, s along ``axis``), by components."""
    if q is None:
        z = np.zeros_like(c)
        comps = [z, z, z]
        comps[_AXIS[axis]] = s
        return (c, *comps)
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


def _qmul_c(
    p: tuple[NDArray[np.float64], ...], q: tuple[NDArray[np.float64], ...]
) -> tuple[NDArray[np.float64], ...]:
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return (
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    )


def _euler_c(
    seq: str, angles_rad: list[NDArray[np.float64] | None], n: int
) -> tuple[NDArray[np.float64], ...]:
    intrinsic = seq.isupper()
    q = None
    for axis, col in zip(seq.lower(), angles_rad, strict=True):
        if col is None:
            continue
        half = 0.5 * col
        q = _elementary(q, axis, np.cos(half), np.sin(half), right=intrinsic)
    if q is None:
        one, zero = np.ones(n), np.zeros(n)
        return (one, zero, zero, zero)
    return q


def euler_quat(seq: str, angles_rad: NDArray[np.float64]) -> NDArray[np.float64]:
    """Quaternions of Euler angles (n, 3), radians, scipy's ``seq`` rules.

    Upper-case ``seq`` is intrinsic (``R = R_a R_b R_c``), lower-case
    extrinsic (``R = R_c R_b R_a``). All-zero columns are skipped.
    """
    a = np.asarray(angles_rad, dtype=np.float64)
    cols = [a[:, k] if np.any(a[:, k]) else None for k in range(3)]
    return np.stack(_euler_c(seq, cols, a.shape[0]), axis=-1)


Components = tuple[
    NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]
]


def segment_components(
    model: HandModel,
    angles_deg: NDArray[np.float64],
    root: NDArray[np.float64] | None = None,
) -> list[Components | None]:
    """Forward kinematics as per-sensor (w, x, y, z) component arrays.

    The hot-path form of :func:`segment_quaternions`: one tuple of four
    contiguous (n,) arrays per sensor (``None`` for the identity).
    """
    n = angles_deg.shape[0]
    rad = np.radians(np.asarray(angles_deg, dtype=np.float64).T)  # (n_joints, n)
    rel: dict[int, tuple[NDArray[np.float64], ...]] = {}
    for _p, c, seq, cols in model._edges:
        rel[c] = _euler_c(seq, [rad[col] if col >= 0 else None for col in cols], n)
    order = model._order
    comps: list[Components | None] = [None] * model.n_sensors
    if root is not None:
        r = np.broadcast_to(np.asarray(root, dtype=np.float64), (n, 4))
        comps[order[0]] = tuple(np.ascontiguousarray(r[:, k]) for k in range(4))  # type: ignore[assignment]
    index = {s.name: i for i, s in enumerate(model.sensors)}
    for i in order[1:]:
        parent = comps[index[model.sensors[i].parent]]  # type: ignore[index]
        if i not in rel:
            comps[i] = parent
        elif parent is None:
            comps[i] = rel[i]  # type: ignore[assignment]
        else:
            comps[i] = _qmul_c(parent, rel[i])  # type: ignore[assignment]
    return comps


def stack_components(comps: list[Components | None], n: int) -> NDArray[np.float64]:
    """(n, len(comps), 4) array of per-sensor component tuples."""
    out = np.empty((n, len(comps), 4))
    for i, q in enumerate(comps):
        if q is None:
            out[:, i] = (1.0, 0.0, 0.0, 0.0)
        else:
            for k in range(4):
                out[:, i, k] = q[k]
    return out


def segment_quaternions(
    model: HandModel,
    angles_deg: NDArray[np.float64],
    root: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """Forward kinematics as :meth:`HandModel.segment_rotations`, as arrays.

    Parameters
    ----------
    model : HandModel
    angles_deg : ndarray of shape (n, n_joints)
    root : ndarray of shape (n, 4) or (4,), optional
        World orientation of the root segment, (w, x, y, z).

    Returns
    -------
    quaternions : ndarray of shape (n, n_sensors, 4)
        Segment-to-world, (w, x, y, z), in sensor order.
    """
    return stack_components(
        segment_components(model, angles_deg, root), angles_deg.shape[0]
    )


def qmul_const(q: Components, c: NDArray[np.float64]) -> Components:
    """``q * c`` for component arrays ``q`` and one constant quaternion ``c``."""
    return _qmul_c(q, tuple(float(v) for v in c))  # type: ignore[arg-type,return-value]


def rotate_const(
    q: Components, v: tuple[float, float, float]
) -> tuple[NDArray[np.float64], ...]:
    """Rotate one constant vector ``v`` by component quaternions ``q``."""
    w, x, y, z = q
    vx, vy, vz = (float(c) for c in v)
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def small_rotation(
    vx: NDArray[np.float64], vy: NDArray[np.float64], vz: NDArray[np.float64]
) -> Components:
    """A unit quaternion for a small rotation vector, as components.

    ``normalise(1, v / 2)``: the rotation by ``2 atan(|v| / 2)`` about ``v``,
    which is ``|v|`` to within ``|v|**3 / 12``. Used for random errors, whose
    law this leaves unchanged at the sizes they have (degrees).
    """
    hx, hy, hz = 0.5 * vx, 0.5 * vy, 0.5 * vz
    inv = 1.0 / np.sqrt(1.0 + hx * hx + hy * hy + hz * hz)
    return (inv, hx * inv, hy * inv, hz * inv)


def to_rotation(q: NDArray[np.float64]) -> Rotation:
    """scipy Rotation of (w, x, y, z) quaternions (normalised by scipy)."""
    return Rotation.from_quat(np.asarray(q, dtype=np.float64), scalar_first=True)


def euler_of(q: NDArray[np.float64], seq: str) -> NDArray[np.float64]:
    """Euler angles in degrees of (..., 4) quaternions; NaN rows stay NaN."""
    q = np.asarray(q, dtype=np.float64)
    flat = q.reshape(-1, 4)
    out = np.full((flat.shape[0], 3), np.nan)
    ok = np.isfinite(flat).all(axis=1)
    if ok.any():
        out[ok] = to_rotation(flat[ok]).as_euler(
            seq, degrees=True, suppress_warnings=True
        )
    return out.reshape(*q.shape[:-1], 3)
