"""JointImportanceSelector: which joints carry the tool's motion, and keep the top k."""

from __future__ import annotations

import warnings
from numbers import Integral, Real

import numpy as np
from sklearn.base import BaseEstimator, _fit_context, clone
from sklearn.feature_selection import SelectorMixin
from sklearn.inspection import permutation_importance
from sklearn.model_selection import GroupShuffleSplit, train_test_split
from sklearn.tree import DecisionTreeRegressor
from sklearn.utils.validation import check_is_fitted, validate_data

from .._checks import HasMethods, Interval, StrOptions

__all__ = ["JointImportanceSelector"]


class JointImportanceSelector(SelectorMixin, BaseEstimator):
    """Rank joints by importance for each output and keep the ``k`` best.

    Two methods: the study's, the mean decrease in impurity (MDI) of a
    decision tree fitted per output on all the data; and the sound one,
    permutation importance on held-out data (how much each output's r2 drops
    when one joint's column is shuffled), which does not favour
    high-cardinality features and measures generalisation, not fit.

    Parameters
    ----------
    method : {"mdi", "permutation"}, default="permutation"
        How importance is measured.
    k : int or "all", default=5
        How many features to keep.
    estimator : regressor, default=None
        Model fitted per output; ``None`` is a ``DecisionTreeRegressor``
        (``min_samples_leaf=5``). ``"mdi"`` needs ``feature_importances_``.
    test_size : float, default=0.25
        Held-out fraction for ``"permutation"``: the last rows in time order,
        or whole groups when ``groups`` are passed to ``fit``.
    n_repeats : int, default=5
        Shuffles per feature for ``"permutation"``.
    random_state : int, RandomState instance or None, default=None

    Attributes
    ----------
    importances_ : ndarray of shape (n_outputs, n_features)
        Importance of each feature for each output (MDI sums to 1 per
        output; permutation values are drops in r2).
    scores_ : ndarray of shape (n_features,)
        Mean over outputs of each output's importances scaled to sum 1.
    ranking_ : ndarray of shape (n_features,)
        Feature indices, most important first.
    n_features_in_ : int
    feature_names_in_ : ndarray of str
        Input column names, when X had them.

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> X = rng.normal(size=(300, 6))
    >>> y = np.c_[3 * X[:, 2] + 0.1 * rng.normal(size=300), X[:, 4] ** 2]
    >>> sel = JointImportanceSelector(method="mdi", k=2, random_state=0).fit(X, y)
    >>> sel.get_support(indices=True)
    array([2, 4])
    >>> sel.importances_.shape
    (2, 6)
    """

    _parameter_constraints: dict = {
        "method": [StrOptions({"mdi", "permutation"})],
        "k": [Interval(Integral, 1, None, closed="left"), StrOptions({"all"})],
        "estimator": [HasMethods(["fit", "predict"]), None],
        "test_size": [Interval(Real, 0, 1, closed="neither")],
        "n_repeats": [Interval(Integral, 1, None, closed="left")],
        "random_state": ["random_state"],
    }

    def __init__(
        self,
        *,
        method="permutation",
        k=5,
        estimator=None,
        test_size=0.25,
        n_repeats=5,
        random_state=None,
    ):
        self.method = method
        self.k = k
        self.estimator = estimator
        self.test_size = test_size
        self.n_repeats = n_repeats
        self.random_state = random_state

    @_fit_context(prefer_skip_nested_validation=False)
    def fit(self, X, y, groups=None):
        """Measure each feature's importance for each output.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            Joint angles (or any features).
        y : array-like of shape (n_samples,) or (n_samples, n_outputs)
            Targets.
        groups : array-like of shape (n_samples,), default=None
            Session ids; with ``"permutation"`` whole sessions are held out.

        Returns
        -------
        self : JointImportanceSelector
        """
        X, y = validate_data(self, X, y, multi_output=True, y_numeric=True, reset=True)
        Y = y.reshape(len(y), -1)
        n_features = X.shape[1]
        if self.k != "all" and self.k > n_features:
            # As SelectKBest: keep everything, and say so.
            warnings.warn(
                f"k={self.k!r} is more than the {n_features} features of X; all "
                "features are kept.",
                UserWarning,
                stacklevel=2,
            )
        base = (
            self.estimator
            if self.estimator is not None
            else DecisionTreeRegressor(min_samples_leaf=5)
        )
        if self.method == "mdi":
            importances = self._mdi(base, X, Y)
        else:
            importances = self._permutation(base, X, Y, groups)
        scaled = np.clip(importances, 0.0, None)
        totals = scaled.sum(axis=1, keepdims=True)
        scaled = np.divide(scaled, totals, out=np.zeros_like(scaled), where=totals > 0)
        self.importances_ = importances
        self.scores_ = scaled.mean(axis=0)
        self.ranking_ = np.argsort(-self.scores_, kind="stable")
        return self

    def _seeded(self, base):
        est = clone(base)
        if "random_state" in est.get_params():
            rs = self.random_state
            est.set_params(
                random_state=rs
                if not isinstance(rs, np.random.RandomState)
                else rs.randint(2**31)
            )
        return est

    def _mdi(self, base, X, Y):
        out = np.empty((Y.shape[1], X.shape[1]))
        for j in range(Y.shape[1]):
            est = self._seeded(base).fit(X, Y[:, j])
            if not hasattr(est, "feature_importances_"):
                raise ValueError(
                    f"method='mdi' needs an estimator with feature_importances_ "
                    f"(a tree or forest); {type(est).__name__} has none. Use "
                    "method='permutation'."
                )
            out[j] = est.feature_importances_
        return out

    def _permutation(self, base, X, Y, groups):
        if groups is not None:
            groups = np.asarray(groups)
            if groups.shape != (X.shape[0],):
                raise ValueError(
                    f"groups must have one entry per row of X ({X.shape[0]}), got "
                    f"shape {groups.shape!r}."
                )
            if np.unique(groups).size < 2:
                raise ValueError(
                    "groups has a single group; hold-out by group needs at least two."
                )
            splitter = GroupShuffleSplit(
                n_splits=1, test_size=self.test_size, random_state=self.random_state
            )
            train, test = next(splitter.split(X, Y, groups))
        else:
            train, test = train_test_split(
                np.arange(X.shape[0]), test_size=self.test_size, shuffle=False
            )
        if len(test) < 2 or len(train) < 2:
            raise ValueError(
                f"too few rows ({X.shape[0]}) to hold out test_size={self.test_size!r} "
                "for permutation importance; pass more data or use method='mdi'."
            )
        out = np.empty((Y.shape[1], X.shape[1]))
        for j in range(Y.shape[1]):
            est = self._seeded(base).fit(X[train], Y[train, j])
            result = permutation_importance(
                est,
                X[test],
                Y[test, j],
                scoring="r2",
                n_repeats=self.n_repeats,
                random_state=self.random_state,
            )
            out[j] = result.importances_mean
        return out

    def _get_support_mask(self):
        check_is_fitted(self)
        k = self.n_features_in_ if self.k == "all" else min(self.k, self.n_features_in_)
        mask = np.zeros(self.n_features_in_, dtype=bool)
        mask[self.ranking_[:k]] = True
        return mask

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.target_tags.required = True
        return tags
