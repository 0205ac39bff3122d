"""Small helpers over :class:`scipy.spatial.transform.Rotation`.

Quaternions are (w, x, y, z), scalar first, at every public boundary of
handtool, as the BNO055 and the NDI Combined API send them. ``q`` and ``-q``
are the same rotation: never average or interpolate quaternion components;
use :meth:`Rotation.mean` and :class:`~scipy.spatial.transform.Slerp`.

Angles are in degrees. Any difference of angles is wrapped to [-180, 180)
before it is used, so 179 and -179 are 2 degrees apart, not 358.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from ._quaternion import qcanonical

__all__ = [
    "angle_difference",
    "canonical_quaternion",
    "check_quaternions",
    "geodesic_angle",
    "quaternions_to_rotation",
    "relative_rotation",
    "rotation_to_quaternions",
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
    q: ArrayLike, *, norm_tolerance: float = 0.05, name: str = "q"
) -> NDArray[np.float64]:
    """Validate (w, x, y, z) quaternions and return them normalised.

    Raw sensor quaternions are not exactly unit length (BNO055: Q14 fixed
    point); they are accepted when their norm is within ``norm_tolerance`` of
    one. Zero, NaN, infinite or clearly non-unit quaternions are errors.

    Parameters
    ----------
    q : array-like of shape (..., 4)
        Quaternions, scalar first (w, x, y, z).
    norm_tolerance : float, default=0.05
        Largest accepted ``|norm - 1|``. Use ``np.inf`` to accept any
        non-zero quaternion.
    name : str, default="q"
        Name used in error messages.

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
    """
    arr = np.asarray(q, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != 4:
        raise ValueError(
            f"{name} must have 4 components (w, x, y, z) on its last axis, "
            f"got shape {arr.shape!r}."
        )
    flat = arr.reshape(-1, 4)
    finite = np.isfinite(flat).all(axis=1)
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        raise ValueError(
            f"{name}[{i}] = {flat[i].tolist()!r} contains NaN or infinity; "
            "drop or mark missing samples before converting them."
        )
    norms = np.linalg.norm(flat, axis=1)
    zero = norms < 1e-12
    if zero.any():
        i = int(np.flatnonzero(zero)[0])
        raise ValueError(
            f"{name}[{i}] = {flat[i].tolist()!r} is a zero quaternion; "
            "a sensor that reports zeros is not delivering orientation."
        )
    off = np.abs(norms - 1.0) > norm_tolerance
    if off.any():
        i = int(np.flatnonzero(off)[0])
        raise ValueError(
            f"{name}[{i}] = {flat[i].tolist()!r} has norm {norms[i]:.6g}, more "
            f"than norm_tolerance={norm_tolerance!r} away from 1. Quaternions "
            "must be (w, x, y, z) unit quaternions; check the scale of the "
            "raw values (BNO055: divide by 2**14) or raise norm_tolerance."
        )
    return (flat / norms[:, None]).reshape(arr.shape)


def quaternions_to_rotation(
    q: ArrayLike, *, norm_tolerance: float = 0.05, name: str = "q"
) -> Rotation:
    """Build a scipy :class:`Rotation` from (w, x, y, z) quaternions.

    Parameters
    ----------
    q : array-like of shape (4,) or (n, 4)
        Quaternions, scalar first. Validated by :func:`check_quaternions`.
    norm_tolerance : float, default=0.05
        See :func:`check_quaternions`.
    name : str, default="q"
        Name used in error messages.

    Returns
    -------
    rotation : scipy.spatial.transform.Rotation

    Examples
    --------
    >>> r = quaternions_to_rotation([0.0, 0.0, 0.0, 1.0])
    >>> np.round(r.as_euler("xyz", degrees=True), 6) + 0.0
    array([  0.,   0., 180.])
    """
    return Rotation.from_quat(
        check_quaternions(q, norm_tolerance=norm_tolerance, name=name),
        scalar_first=True,
    )


def rotation_to_quaternions(
    rotation: Rotation, *, canonical: bool = True
) -> NDArray[np.float64]:
    """Return (w, x, y, z) quaternions of a scipy :class:`Rotation`.

    Parameters
    ----------
    rotation : scipy.spatial.transform.Rotation
    canonical : bool, default=True
        Return the representative with ``w >= 0`` (see
        :func:`canonical_quaternion`).

    Returns
    -------
    q : ndarray of shape (4,) or (n, 4)

    Examples
    --------
    >>> rotation_to_quaternions(Rotation.identity())
    array([1., 0., 0., 0.])
    """
    return rotation.as_quat(canonical=canonical, scalar_first=True)


def canonical_quaternion(q: ArrayLike) -> NDArray[np.float64]:
    """Pick the sign of each quaternion so that ``w > 0``.

    ``q`` and ``-q`` are the same rotation. With ``w == 0`` the first
    non-zero of x, y, z is made positive, so the choice is unique.

    Parameters
    ----------
    q : array-like of shape (..., 4)
        Quaternions, scalar first (w, x, y, z). Not normalised.

    Returns
    -------
    q_canonical : ndarray of the same shape

    Examples
    --------
    >>> canonical_quaternion([[-1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0]])
    array([[ 1., -0., -0., -0.],
           [-0., -0.,  1., -0.]])
    """
    arr = np.asarray(q, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != 4:
        raise ValueError(
            f"q must have 4 components (w, x, y, z) on its last axis, "
            f"got shape {arr.shape!r}."
        )
    return qcanonical(arr)


def relative_rotation(parent: Rotation, child: Rotation) -> Rotation:
    """Rotation of ``child`` expressed in the frame of ``parent``.

    With both mapping their sensor frame to the world (scipy's convention),
    this is ``inv(parent) * child``: the anatomical joint rotation when
    ``parent`` and ``child`` are two segments of a limb.

    Parameters
    ----------
    parent, child : scipy.spatial.transform.Rotation
        Single rotations or stacks of equal length (one broadcasts).

    Returns
    -------
    relative : scipy.spatial.transform.Rotation

    Examples
    --------
    >>> parent = Rotation.from_euler("z", 30, degrees=True)
    >>> child = Rotation.from_euler("z", 75, degrees=True)
    >>> float(np.round(relative_rotation(parent, child).magnitude(), 12))
    0.785398163397
    """
    return parent.inv() * child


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
