"""QuaternionToEuler: blocks of (w, x, y, z) quaternions -> Euler angles."""

from __future__ import annotations

from numbers import Real

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin, _fit_context
from sklearn.utils.validation import (
    check_is_fitted,
    validate_data,
)

from .._checks import Interval
from .._quaternion import check_euler_seq, qto_euler
from .._stepper import Stateless
from ._base import StepperTransformerMixin, input_feature_names
from ._validation import check_quaternion_blocks

__all__ = ["QuaternionToEuler"]


class QuaternionToEuler(StepperTransformerMixin, TransformerMixin, BaseEstimator):
    """Euler angles of every quaternion in a row, vectorised.

    Columns come in blocks of four, (w, x, y, z), scalar first; each block
    becomes three angles in the order of ``seq``. Use it for features that
    are orientations (IMU segments, tracker poses). For joint angles between
    segments use :class:`JointAngles` instead: Euler angles of each sensor in
    the world frame are not anatomical.

    Parameters
    ----------
    seq : str, default="xyz"
        Euler sequence in scipy's notation: three axes from ``"xyz"``
        (extrinsic) or ``"XYZ"`` (intrinsic), no two neighbours equal.
    degrees : bool, default=True
        Output degrees, else radians.
    norm_tolerance : float, default=0.05
        Largest accepted ``|norm - 1|`` of an input quaternion.

    Attributes
    ----------
    n_features_in_ : int
        ``4 * k``.
    feature_names_in_ : ndarray of str
        Input column names, when X had them.

    Examples
    --------
    >>> import numpy as np
    >>> X = np.array([[1.0, 0.0, 0.0, 0.0, np.cos(np.pi / 8), 0.0, 0.0, np.sin(np.pi / 8)]])
    >>> QuaternionToEuler().fit_transform(X).round(6) + 0.0
    array([[ 0.,  0.,  0.,  0.,  0., 45.]])
    """

    _parameter_constraints: dict = {
        "seq": [str],
        "degrees": ["boolean"],
        "norm_tolerance": [Interval(Real, 0, None, closed="left")],
    }

    def __init__(self, *, seq="xyz", degrees=True, norm_tolerance=0.05):
        self.seq = seq
        self.degrees = degrees
        self.norm_tolerance = norm_tolerance

    @_fit_context(prefer_skip_nested_validation=True)
    def fit(self, X, y=None):
        """Check that X holds blocks of quaternions.

        Parameters
        ----------
        X : array-like of shape (n_samples, 4 * k)
            Quaternions, scalar first.
        y : None
            Ignored.

        Returns
        -------
        self : QuaternionToEuler
        """
        check_euler_seq(self.seq)
        X = validate_data(self, X, dtype=np.float64, reset=True)
        check_quaternion_blocks(X, norm_tolerance=self.norm_tolerance)
        return self

    def transform(self, X):
        """Euler angles of each quaternion.

        Parameters
        ----------
        X : array-like of shape (n_samples, 4 * k)
            Quaternions (w, x, y, z), scalar first.

        Returns
        -------
        angles : ndarray of shape (n_samples, 3 * k)
        """
        check_is_fitted(self)
        X = validate_data(self, X, dtype=np.float64, reset=False)
        q = check_quaternion_blocks(X, norm_tolerance=self.norm_tolerance)
        n, k, _ = q.shape
        return qto_euler(q, self.seq, degrees=self.degrees).reshape(n, 3 * k)

    def get_feature_names_out(self, input_features=None):
        """Name the outputs ``<sensor>_<axis>``, from ``<sensor>_qw`` style input names.

        Parameters
        ----------
        input_features : array-like of str or None, default=None

        Returns
        -------
        feature_names_out : ndarray of str objects
        """
        check_is_fitted(self)
        names = input_feature_names(self, input_features)
        out = []
        for b in range(len(names) // 4):
            first = str(names[4 * b])
            prefix = first[:-3] if first.endswith("_qw") else f"q{b}"
            out += [f"{prefix}_{axis}" for axis in self.seq]
        return np.asarray(out, dtype=object)


class _EulerStepper(Stateless):
    """``transform`` of one row, on the same kernel, without its input check."""

    def __init__(self, fitted: QuaternionToEuler):
        self.n_in = fitted.n_features_in_
        self.n_out = 3 * (self.n_in // 4)
        self._seq = fitted.seq
        self._degrees = fitted.degrees

    def step(self, row: np.ndarray) -> np.ndarray:
        # qto_euler reads only ratios of the components: no normalisation needed
        return qto_euler(row.reshape(-1, 4), self._seq, degrees=self._degrees).ravel()


QuaternionToEuler._stepper_class = _EulerStepper
