"""Small helpers over :class:`scipy.spatial.transform.Rotation`.

Quaternions are (w, x, y, z), scalar first, at every public boundary of
handtool, as the BNO055 and the NDI Combined API send them. ``q`` and ``-q``
are the same rotation: never average or interpolate quaternion components;
use :meth:`Rotation.mean` and :class:`~scipy.spatial.transform.Slerp`.

Angles are in degrees. Any difference of angles is wrapped to [-180, 180)
before it is used, so 179 and -179 are 2 degrees apart, not 358.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

__all__ = [
    "angle_difference",
    "check_quaternions",
    "geodesic_angle",
    "wrap_degrees",
]


def wrap_degrees(angles: ArrayLike) -> NDArray[np.float64]:
    """Wrap angles in degrees to the half-open interval [-180, 180).

    Parameters
    ----------
    angles : array-like
        Angles in degrees, any shape. NaN stays NaN.

    Returns
    -------
    wrapped : ndarray of float64
        The same angles in [-180, 180).

    Examples
    --------
    >>> wrap_degrees([179.0, 180.0, 181.0, -180.0, 540.0])
    array([ 179., -180., -179., -180., -180.])
    """
    a = np.asarray(angles, dtype=np.float64)
    wrapped = np.mod(a + 180.0, 360.0) - 180.0
    # np.mod can round a tiny negative to exactly 360.0 - 180.0 = 180.0.
    return np.where(wrapped >= 180.0, wrapped - 360.0, wrapped)


def angle_difference(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """Return ``a - b`` in degrees, wrapped to [-180, 180).

    Parameters
    ----------
    a, b : array-like
        Angles in degrees, broadcastable against each other.

    Returns
    -------
    difference : ndarray of float64

    Examples
    --------
    >>> angle_difference([179.0, -170.0], [-179.0, 170.0])
    array([-2., 20.])
    """
    return wrap_degrees(np.subtract(a, b, dtype=np.float64))


def check_quaternions(
    q: ArrayLike,
    *,
    norm_tolerance: float = 0.05,
    name: str = "q",
    labels: Sequence[str] | None = None,
) -> NDArray[np.float64]:
    """Validate (w, x, y, z) quaternions and return them normalised.

    Raw sensor quaternions are not exactly unit length (BNO055: Q14 fixed
    point); they are accepted when their norm is within ``norm_tolerance`` of
    one. Zero, NaN, infinite or clearly non-unit quaternions are errors. The
    one quaternion check of handtool: the transformers call it on their
    input reshaped to (n_samples, n_sensors, 4), with the sensor names.

    Parameters
    ----------
    q : array-like of shape (..., 4)
        Quaternions, scalar first (w, x, y, z).
    norm_tolerance : float, default=0.05
        Largest accepted ``|norm - 1|``. Use ``np.inf`` to accept any
        non-zero quaternion.
    name : str, default="q"
        Name used in error messages.
    labels : sequence of str, optional
        A name for each quaternion along the second-to-last axis (the
        sensors of a (n_samples, n_sensors, 4) array): an error then names
        the row, the sensor and its columns in the (n_samples, 4 *
        n_sensors) input, e.g. ``X[2], th_base (columns 8-11)``.

    Returns
    -------
    q_unit : ndarray of shape (..., 4)
        The quaternions divided by their norms.

    Raises
    ------
    ValueError
        If the last axis is not 4 long, or a quaternion is zero, non-finite
        or outside the norm tolerance. The message gives the first offender.

    Examples
    --------
    >>> check_quaternions([2.0, 0.0, 0.0, 0.0], norm_tolerance=np.inf)
    array([1., 0., 0., 0.])
    >>> check_quaternions([0.0, 0.0, 0.0, 0.0])
    Traceback (most recent call last):
    ...
    ValueError: q[0] = [0.0, 0.0, 0.0, 0.0] is a zero quaternion; ...
    >>> check_quaternions(np.zeros((1, 2, 4)), name="X", labels=["hand", "wrist"])
    Traceback (most recent call last):
    ...
    ValueError: X[0], hand (columns 0-3) = [0.0, 0.0, 0.0, 0.0] is a zero quaternion; ...
    """
    arr = np.asarray(q, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != 4:
        raise ValueError(
            f"{name} must have 4 components (w, x, y, z) on its last axis, "
            f"got shape {arr.shape!r}."
        )
    if labels is not None and (arr.ndim < 2 or len(labels) != arr.shape[-2]):
        raise ValueError(
            f"labels names {len(labels)} quaternions, but {name} has shape "
            f"{arr.shape!r}; give one label per entry of the second-to-last axis."
        )
    norms = np.sqrt(np.einsum("...i,...i->...", arr, arr))
    finite = np.isfinite(arr).all(axis=-1)
    zero = finite & (norms < 1e-12)
    off = finite & ~zero & (np.abs(norms - 1.0) > norm_tolerance)
    bad = ~finite | zero | off
    if bad.any():
        flat = int(np.flatnonzero(bad.reshape(-1))[0])
        value = arr.reshape(-1, 4)[flat].tolist()
        norm = float(norms.reshape(-1)[flat])
        if labels is not None:
            block = flat % arr.shape[-2]
            row = np.unravel_index(flat // arr.shape[-2], arr.shape[:-2] or (1,))
            index = ", ".join(str(int(i)) for i in row)
            where = f"{name}[{index}], {labels[block]} (columns {4 * block}-{4 * block + 3})"
        else:
            where = f"{name}[{flat}]"
        if not finite.reshape(-1)[flat]:
            problem = (
                "contains NaN or infinity; drop or mark missing samples before "
                "converting them."
            )
        elif zero.reshape(-1)[flat]:
            problem = (
                "is a zero quaternion; a sensor that reports zeros is not "
                "delivering orientation."
            )
        else:
            problem = (
                f"has norm {norm:.6g}, more than norm_tolerance={norm_tolerance!r} "
                "away from 1. Quaternions must be (w, x, y, z) unit quaternions; "
                "check the scale of the raw values (BNO055: divide by 2**14, the "
                "legacy board format by 10000) or raise norm_tolerance."
            )
        raise ValueError(f"{where} = {value!r} {problem}")
    return arr / norms[..., None]


def geodesic_angle(
    a: Rotation, b: Rotation, *, degrees: bool = True
) -> NDArray[np.float64] | float:
    """Angle of the smallest rotation taking ``a`` to ``b``.

    This is the geodesic distance on SO(3), in [0, 180] degrees; it does not
    depend on the Euler convention and has no wrap-around.

    Parameters
    ----------
    a, b : scipy.spatial.transform.Rotation
        Single rotations or stacks of equal length.
    degrees : bool, default=True
        Return degrees, else radians.

    Returns
    -------
    angle : float or ndarray of shape (n,)

    Examples
    --------
    >>> a = Rotation.from_euler("x", 170, degrees=True)
    >>> b = Rotation.from_euler("x", -170, degrees=True)
    >>> round(float(geodesic_angle(a, b)), 9)
    20.0
    """
    angle = (a.inv() * b).magnitude()
    return np.degrees(angle) if degrees else angle
