"""AngleEncoder: angles -> (sin, cos) pairs, inverted exactly with atan2."""

from __future__ import annotations

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin, _fit_context
from sklearn.utils.validation import (
    check_is_fitted,
    validate_data,
)

from .._stepper import Stateless
from ..rotations import wrap_degrees
from ._base import StepperTransformerMixin, input_feature_names

__all__ = ["AngleEncoder"]


class AngleEncoder(StepperTransformerMixin, TransformerMixin, BaseEstimator):
    """Encode angle columns as (sin, cos) so a regressor can cross the wrap.

    A yaw that moves from 179 to -179 degrees jumps by 358 in degrees but not
    at all in (sin, cos). Use the encoder as the ``transformer`` of
    :class:`sklearn.compose.TransformedTargetRegressor`: the regressor learns
    the encoded targets and predictions are decoded with ``atan2`` to
    [-180, 180). Columns not listed pass through unchanged.

    Parameters
    ----------
    angle_columns : array-like of int, or None, default=None
        Indices of the angle columns; ``None`` encodes every column. For the
        study's targets (roll, pitch, yaw, jaw) use ``[0, 1, 2]``.
    degrees : bool, default=True
        Angles are in degrees, else radians (decoded to [-pi, pi)).

    Attributes
    ----------
    angle_columns_ : ndarray of int
        The encoded columns.
    n_features_in_ : int
    feature_names_in_ : ndarray of str
        Input column names, when X had them.

    Examples
    --------
    >>> import numpy as np
    >>> y = np.array([[179.0, 12.0], [-179.0, 14.0]])
    >>> enc = AngleEncoder(angle_columns=[0]).fit(y)
    >>> enc.transform(y).round(4)
    array([[ 0.0175, -0.9998, 12.    ],
           [-0.0175, -0.9998, 14.    ]])
    >>> enc.inverse_transform(enc.transform(y)).round(9)
    array([[ 179.,   12.],
           [-179.,   14.]])
    >>> enc.get_feature_names_out(["yaw", "jaw"])
    array(['yaw_sin', 'yaw_cos', 'jaw'], dtype=object)
    """

    _parameter_constraints: dict = {
        "angle_columns": ["array-like", None],
        "degrees": ["boolean"],
    }

    def __init__(self, *, angle_columns=None, degrees=True):
        self.angle_columns = angle_columns
        self.degrees = degrees

    @_fit_context(prefer_skip_nested_validation=True)
    def fit(self, X, y=None):
        """Resolve which columns are angles.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
        y : None
            Ignored.

        Returns
        -------
        self : AngleEncoder
        """
        X = validate_data(self, X, dtype=np.float64, reset=True)
        n = X.shape[1]
        if self.angle_columns is None:
            cols = np.arange(n)
        else:
            cols = np.asarray(self.angle_columns)
            if (
                cols.ndim != 1
                or not np.issubdtype(cols.dtype, np.integer)
                or cols.size == 0
            ):
                raise ValueError(
                    f"angle_columns must be a non-empty list of column indices, got "
                    f"{self.angle_columns!r}."
                )
            if cols.min() < -n or cols.max() >= n:
                raise ValueError(
                    f"angle_columns={self.angle_columns!r} names a column outside "
                    f"0..{n - 1} of X, which has {n} columns."
                )
            cols = np.unique(np.mod(cols, n))
        self.angle_columns_ = cols
        is_angle = np.zeros(n, dtype=bool)
        is_angle[cols] = True
        # Output layout: each input column in order, angles as a (sin, cos) pair.
        widths = np.where(is_angle, 2, 1)
        self._out_start = np.concatenate([[0], np.cumsum(widths)[:-1]])
        self._is_angle = is_angle
        self._n_out = int(widths.sum())
        return self

    def transform(self, X):
        """Replace each angle column by its (sin, cos).

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)

        Returns
        -------
        X_enc : ndarray of shape (n_samples, n_features + n_angle_columns)
        """
        check_is_fitted(self)
        X = validate_data(self, X, dtype=np.float64, reset=False)
        out = np.empty((X.shape[0], self._n_out))
        rad = np.radians(X[:, self._is_angle]) if self.degrees else X[:, self._is_angle]
        starts = self._out_start[self._is_angle]
        out[:, starts] = np.sin(rad)
        out[:, starts + 1] = np.cos(rad)
        out[:, self._out_start[~self._is_angle]] = X[:, ~self._is_angle]
        return out

    def inverse_transform(self, X):
        """Decode (sin, cos) pairs back to angles with atan2.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features + n_angle_columns)

        Returns
        -------
        X_orig : ndarray of shape (n_samples, n_features)
            Angles in [-180, 180) (or [-pi, pi) in radians).
        """
        check_is_fitted(self)
        X = np.asarray(X, dtype=np.float64)
        if X.ndim == 1:
            X = X[:, None]
        if X.ndim != 2 or X.shape[1] != self._n_out:
            raise ValueError(
                f"inverse_transform expects {self._n_out} columns (the encoded width), "
                f"got shape {X.shape!r}."
            )
        starts = self._out_start[self._is_angle]
        out = np.empty((X.shape[0], self.n_features_in_))
        angle = np.arctan2(X[:, starts], X[:, starts + 1])
        if self.degrees:
            out[:, self._is_angle] = wrap_degrees(np.degrees(angle))
        else:
            out[:, self._is_angle] = np.mod(angle + np.pi, 2 * np.pi) - np.pi
        out[:, ~self._is_angle] = X[:, self._out_start[~self._is_angle]]
        return out

    def get_feature_names_out(self, input_features=None):
        """``<name>_sin``, ``<name>_cos`` for angles, ``<name>`` otherwise.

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
        for name, angle in zip(names, self._is_angle, strict=True):
            out += [f"{name}_sin", f"{name}_cos"] if angle else [str(name)]
        return np.asarray(out, dtype=object)

    def _make_inverse_stepper(self):
        """A one-row inverse transform, for a TransformedTargetRegressor's output."""
        check_is_fitted(self)
        return _InverseStepper(self)


class _ForwardStepper(Stateless):
    """One-row ``transform``: angles to (sin, cos), the rest copied."""

    def __init__(self, fitted: AngleEncoder):
        self.n_in = fitted.n_features_in_
        self.n_out = fitted._n_out
        self._angle = fitted._is_angle.copy()
        self._sin = fitted._out_start[fitted._is_angle]
        self._plain_dst = fitted._out_start[~fitted._is_angle]
        self._scale = np.pi / 180.0 if fitted.degrees else 1.0
        self._out = np.empty(self.n_out)

    def step(self, row: np.ndarray) -> np.ndarray:
        rad = row[self._angle] * self._scale
        self._out[self._sin] = np.sin(rad)
        self._out[self._sin + 1] = np.cos(rad)
        self._out[self._plain_dst] = row[~self._angle]
        return self._out


class _InverseStepper(Stateless):
    def __init__(self, fitted: AngleEncoder):
        self.n_in = fitted._n_out
        self.n_out = fitted.n_features_in_
        self._angle = fitted._is_angle.copy()
        self._sin = fitted._out_start[fitted._is_angle]
        self._plain_src = fitted._out_start[~fitted._is_angle]
        self._degrees = fitted.degrees
        self._out = np.empty(self.n_out)

    def step(self, row: np.ndarray) -> np.ndarray:
        angle = np.arctan2(row[self._sin], row[self._sin + 1])
        if self._degrees:
            self._out[self._angle] = wrap_degrees(np.degrees(angle))
        else:
            self._out[self._angle] = np.mod(angle + np.pi, 2 * np.pi) - np.pi
        self._out[~self._angle] = row[self._plain_src]
        return self._out


AngleEncoder._stepper_class = _ForwardStepper
