"""The simulator's view of the kinematics, and its random rotations.

Forward kinematics are the hand model's
(:meth:`~handtool.hand.KinematicPlan.segment_components`: each sensor's
(w, x, y, z) components as four contiguous arrays, so that the 12-IMU
stream of an hour is a few dozen whole-array operations); the quaternion
arithmetic is :mod:`handtool._quaternion`'s. What is here is the
simulator's own: the small random rotations of its error models. Nothing
here is public.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .._quaternion import Components, qto_euler
from ..hand import HandModel


def segment_components(
    model: HandModel,
    angles_deg: NDArray[np.float64],
    root: NDArray[np.float64] | None = None,
) -> list[Components | None]:
    """Forward kinematics as per-sensor (w, x, y, z) component arrays (the model's)."""
    return model.kinematic_plan.segment_components(angles_deg, root)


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
    """Forward kinematics as (n, n_sensors, 4) arrays (the model's), not canonicalised."""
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
    """Euler angles in degrees of (..., 4) (w, x, y, z) quaternions; NaN rows stay NaN."""
    return qto_euler(q, seq)
