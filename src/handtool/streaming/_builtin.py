"""Allocation-free one-row steppers for scikit-learn's own estimators (private).

Each class takes a fitted sklearn object and exposes the stepper protocol:
``step(row) -> ndarray`` (an internal buffer, overwritten next call),
``reset()``, and ``n_in``/``n_out``. :func:`builtin_stepper` and
:func:`builtin_inverse_stepper` return one, or ``None`` when there is none
for that class (the caller then falls back to ``transform``/``predict``).
"""

from __future__ import annotations

import numpy as np
from sklearn import linear_model
from sklearn.decomposition import PCA, IncrementalPCA
from sklearn.feature_selection import SelectorMixin
from sklearn.preprocessing import (
    MaxAbsScaler,
    MinMaxScaler,
    RobustScaler,
    StandardScaler,
)
from sklearn.tree import DecisionTreeRegressor, ExtraTreeRegressor

from .._stepper import Stateless

__all__ = ["builtin_inverse_stepper", "builtin_stepper"]

# Linear regressors whose predict is exactly X @ coef_.T + intercept_ (exact
# types: a subclass may change predict).
_LINEAR = tuple(
    getattr(linear_model, name)
    for name in (
        "ARDRegression",
        "BayesianRidge",
        "ElasticNet",
        "ElasticNetCV",
        "HuberRegressor",
        "Lars",
        "LarsCV",
        "Lasso",
        "LassoCV",
        "LassoLars",
        "LassoLarsCV",
        "LassoLarsIC",
        "LinearRegression",
        "MultiTaskElasticNet",
        "MultiTaskElasticNetCV",
        "MultiTaskLasso",
        "MultiTaskLassoCV",
        "OrthogonalMatchingPursuit",
        "OrthogonalMatchingPursuitCV",
        "QuantileRegressor",
        "Ridge",
        "RidgeCV",
        "SGDRegressor",
        "TheilSenRegressor",
    )
    if hasattr(linear_model, name)
)


class _ScaleShift(Stateless):
    """out = row * mul + add (MinMaxScaler's direction of operations)."""

    def __init__(self, n: int, mul, add, clip=None):
        self.n_in = self.n_out = n
        self._mul = np.array(mul, dtype=np.float64)
        self._add = np.array(add, dtype=np.float64)
        self._clip = clip
        self._out = np.empty(n)

    def step(self, row: np.ndarray) -> np.ndarray:
        out = self._out
        np.multiply(row, self._mul, out=out)
        out += self._add
        if self._clip is not None:
            np.clip(out, self._clip[0], self._clip[1], out=out)
        return out


class _Divide(Stateless):
    """out = (row - shift) / div, as sklearn's scalers divide (not multiply by 1/scale)."""

    def __init__(self, n: int, shift, div):
        self.n_in = self.n_out = n
        self._shift = None if shift is None else np.array(shift, dtype=np.float64)
        self._div = None if div is None else np.array(div, dtype=np.float64)
        self._out = np.empty(n)

    def step(self, row: np.ndarray) -> np.ndarray:
        out = self._out
        if self._shift is not None:
            np.subtract(row, self._shift, out=out)
        else:
            out[:] = row
        if self._div is not None:
            out /= self._div
        return out


class _Project(Stateless):
    """out = W @ row - offset [/ div]: PCA and linear models."""

    def __init__(self, weight, offset=None, div=None, add=None):
        self._w = np.ascontiguousarray(weight, dtype=np.float64)
        self.n_out, self.n_in = self._w.shape
        self._offset = None if offset is None else np.array(offset, dtype=np.float64)
        self._add = None if add is None else np.array(add, dtype=np.float64).reshape(-1)
        self._div = None if div is None else np.array(div, dtype=np.float64)
        self._out = np.empty(self.n_out)

    def step(self, row: np.ndarray) -> np.ndarray:
        out = self._out
        np.matmul(self._w, row, out=out)
        if self._offset is not None:
            out -= self._offset
        if self._add is not None:
            out += self._add
        if self._div is not None:
            out /= self._div
        return out


class _Take(Stateless):
    """out = row[indices]: any fitted selector."""

    def __init__(self, n_in: int, indices):
        self.n_in = n_in
        self._idx = np.asarray(indices, dtype=np.intp)
        self.n_out = len(self._idx)
        self._out = np.empty(self.n_out)

    def step(self, row: np.ndarray) -> np.ndarray:
        np.take(row, self._idx, out=self._out)
        return self._out


class _Tree(Stateless):
    """Walk a fitted regression tree; compares float32(x) <= threshold as sklearn does."""

    def __init__(self, tree):
        t = tree.tree_
        self._left = t.children_left.tolist()
        self._right = t.children_right.tolist()
        self._feature = t.feature.tolist()
        self._threshold = t.threshold.tolist()
        self._value = np.ascontiguousarray(t.value[:, :, 0], dtype=np.float64)
        self.n_in = tree.n_features_in_
        self.n_out = self._value.shape[1]
        self._x32 = np.empty(self.n_in, dtype=np.float32)
        self._out = np.empty(self.n_out)

    def step(self, row: np.ndarray) -> np.ndarray:
        self._x32[:] = row
        x = self._x32.tolist()
        left, right, feature, threshold = (
            self._left,
            self._right,
            self._feature,
            self._threshold,
        )
        node = 0
        while left[node] != -1:
            node = left[node] if x[feature[node]] <= threshold[node] else right[node]
        self._out[:] = self._value[node]
        return self._out


def _pca(est) -> _Project:
    components = est.components_
    div = None
    if est.whiten:
        div = np.sqrt(est.explained_variance_)
        div[div < np.finfo(div.dtype).eps] = np.finfo(div.dtype).eps
    return _Project(components, offset=est.mean_ @ components.T, div=div)


def builtin_stepper(est):
    """A built-in stepper for a fitted sklearn estimator, or None."""
    kind = type(est)
    n_in = getattr(est, "n_features_in_", None)
    if kind is StandardScaler:
        return _Divide(
            n_in,
            est.mean_ if est.with_mean else None,
            est.scale_ if est.with_std else None,
        )
    if kind is MinMaxScaler:
        return _ScaleShift(
            n_in, est.scale_, est.min_, est.feature_range if est.clip else None
        )
    if kind is MaxAbsScaler:
        return _Divide(n_in, None, est.scale_)
    if kind is RobustScaler:
        return _Divide(
            n_in,
            est.center_ if est.with_centering else None,
            est.scale_ if est.with_scaling else None,
        )
    if kind in (PCA, IncrementalPCA):
        return _pca(est)
    if isinstance(est, SelectorMixin):
        return _Take(n_in, est.get_support(indices=True))
    if kind in _LINEAR:
        coef = np.atleast_2d(np.asarray(est.coef_, dtype=np.float64))
        intercept = np.broadcast_to(
            np.asarray(est.intercept_, dtype=np.float64), (coef.shape[0],)
        )
        return _Project(coef, add=intercept)
    if kind in (DecisionTreeRegressor, ExtraTreeRegressor):
        return _Tree(est)
    return None


def builtin_inverse_stepper(est):
    """A built-in inverse-transform stepper for a fitted sklearn transformer, or None."""
    kind = type(est)
    n = getattr(est, "n_features_in_", None)
    if kind is StandardScaler:
        return _ScaleShift(
            n,
            est.scale_ if est.with_std else np.ones(n),
            est.mean_ if est.with_mean else np.zeros(n),
        )
    if kind is MinMaxScaler:
        return _Divide(n, est.min_, est.scale_)
    return None
