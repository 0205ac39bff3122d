"""The simulator's forward kinematics and random rotations, on component arrays.

The quaternion arithmetic itself is :mod:`handtool._quaternion`'s (shared
with the alignment and the steppers, tested against scipy there); what is
here is specific to the simulator: forward kinematics that keep each
sensor's (w, x, y, z) components as four contiguous arrays, so that the
12-IMU stream of an hour is a few dozen whole-array operations, the small
random rotations of its error models, and scipy's Euler angles with NaN
rows kept. Nothing here is public.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from .._quaternion import Components, euler_components, mul_components
from ..hand import HandModel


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
    rel: dict[int, Components] = {}
    plan = model.kinematic_plan
    for edge in plan.edges:
        rel[edge.child] = euler_components(
            edge.seq, [rad[col] if col >= 0 else None for col in edge.columns], n
        )
    order = plan.order
    comps: list[Components | None] = [None] * model.n_sensors
    if root is not None:
        r = np.broadcast_to(np.asarray(root, dtype=np.float64), (n, 4))
        comps[order[0]] = tuple(np.ascontiguousarray(r[:, k]) for k in range(4))  # type: ignore[assignment]
    for i in order[1:]:
        parent = comps[plan.parents[i]]
        if i not in rel:
            comps[i] = parent
        elif parent is None:
            comps[i] = rel[i]
        else:
            comps[i] = mul_components(parent, rel[i])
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


def euler_of(q: NDArray[np.float64], seq: str) -> NDArray[np.float64]:
    """Euler angles in degrees of (..., 4) (w, x, y, z) quaternions, by scipy.

    NaN rows stay NaN.
    """
    q = np.asarray(q, dtype=np.float64)
    flat = q.reshape(-1, 4)
    out = np.full((flat.shape[0], 3), np.nan)
    ok = np.isfinite(flat).all(axis=1)
    if ok.any():
        out[ok] = Rotation.from_quat(flat[ok], scalar_first=True).as_euler(
            seq, degrees=True, suppress_warnings=True
        )
    return out.reshape(*q.shape[:-1], 3)
