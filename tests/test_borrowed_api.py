"""The private scikit-learn API handtool borrows, checked on the installed version.

What is borrowed: the parameter constraints (``sklearn.utils._param_validation``:
Interval, StrOptions, HasMethods), ``BaseEstimator._validate_params``,
``sklearn.base._fit_context`` and ``sklearn.model_selection._search.BaseSearchCV``.

pyproject.toml bounds scikit-learn from above because of these; a new
version is allowed once this file passes on it. (skorch and torch are used
through their public API only.)
"""

from __future__ import annotations

import tomllib
from numbers import Integral, Real
from pathlib import Path

import pytest
import sklearn
from packaging.requirements import Requirement
from sklearn.base import BaseEstimator, _fit_context
from sklearn.model_selection import GridSearchCV
from sklearn.model_selection._search import BaseSearchCV
from sklearn.utils._param_validation import (
    HasMethods,
    Interval,
    InvalidParameterError,
    StrOptions,
)

ROOT = Path(__file__).resolve().parents[1]


class _Borrower(BaseEstimator):
    _parameter_constraints: dict = {
        "n": [Interval(Integral, 1, None, closed="left")],
        "rate": [Interval(Real, 0, 1, closed="neither"), None],
        "mode": [StrOptions({"a", "b"})],
        "model": [HasMethods(["fit"]), None],
    }

    def __init__(self, *, n=1, rate=None, mode="a", model=None):
        self.n = n
        self.rate = rate
        self.mode = mode
        self.model = model

    @_fit_context(prefer_skip_nested_validation=True)
    def fit(self, X=None, y=None):
        return self


def test_the_constraints_and_fit_context_validate_as_handtool_expects():
    est = _Borrower(n=2, rate=0.5, mode="b", model=_Borrower())
    assert est.fit() is est
    est._validate_params()  # what TorchRegressorBase._check_params calls
    for bad in ({"n": 0}, {"rate": 1.0}, {"mode": "c"}, {"model": 3}):
        with pytest.raises(InvalidParameterError, match=next(iter(bad))):
            _Borrower(**bad).fit()
    assert issubclass(InvalidParameterError, ValueError)


def test_basesearchcv_is_the_base_of_the_searches():
    # make_stepper steps a fitted search as its best_estimator_.
    assert issubclass(GridSearchCV, BaseSearchCV)


def test_the_installed_version_is_within_the_bound():
    # The bound in pyproject.toml is the range this file has been run on.
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    (spec,) = [
        Requirement(r)
        for r in project["project"]["dependencies"]
        if Requirement(r).name == "scikit-learn"
    ]
    assert any(s.operator == "<" for s in spec.specifier), spec
    assert spec.specifier.contains(sklearn.__version__), (spec, sklearn.__version__)
