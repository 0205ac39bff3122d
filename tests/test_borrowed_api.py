"""The private scikit-learn API handtool borrows, checked on the installed version.

What is borrowed: the parameter constraints (``sklearn.utils._param_validation``:
Interval, StrOptions, HasMethods), ``BaseEstimator._validate_params``,
``sklearn.base._fit_context`` and ``sklearn.model_selection._search.BaseSearchCV``;
for :class:`handtool.model_selection.ArchitectureSearchCV`, BaseSearchCV's
private methods (``_get_scorers``, ``_get_routed_params_for_fit``,
``_format_results``, ``_select_best_index``, ``_check_refit_for_multimetric``)
and the pieces of ``_fit_and_score`` it runs in its own order (``_score``,
``_safe_split``, ``_check_method_params``, ``_warn_or_raise_about_fit_failures``,
``_insert_error_scores``, ``_MultimetricScorer._scorers``).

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


def test_the_search_pieces_architecturesearchcv_borrows():
    from inspect import signature

    from sklearn.metrics._scorer import _MultimetricScorer
    from sklearn.model_selection._validation import (
        _insert_error_scores,
        _score,
        _warn_or_raise_about_fit_failures,
    )
    from sklearn.utils.metaestimators import _safe_split
    from sklearn.utils.validation import _check_method_params

    expected = {
        BaseSearchCV._get_scorers: ["self"],
        BaseSearchCV._get_routed_params_for_fit: ["self", "params"],
        BaseSearchCV._format_results: [
            "self",
            "candidate_params",
            "n_splits",
            "out",
            "more_results",
        ],
        BaseSearchCV._select_best_index: ["refit", "refit_metric", "results"],
        BaseSearchCV._check_refit_for_multimetric: ["self", "scores"],
        _score: [
            "estimator",
            "X_test",
            "y_test",
            "scorer",
            "score_params",
            "error_score",
        ],
        _safe_split: ["estimator", "X", "y", "indices", "train_indices"],
        _check_method_params: ["X", "params", "indices"],
        _warn_or_raise_about_fit_failures: ["results", "error_score"],
        _insert_error_scores: ["results", "error_score"],
    }
    for func, names in expected.items():
        assert list(signature(func).parameters) == names, func
    scorer = _MultimetricScorer(scorers={"a": len}, raise_exc=True)
    assert scorer._scorers == {"a": len}


def test_one_module_borrows_the_parameter_constraints():
    # One way to validate parameters: everything takes scikit-learn's
    # constraint objects, and check_number & co., from handtool._checks, so a
    # new scikit-learn is checked in one place.
    src = ROOT / "src" / "handtool"
    borrowers = {
        path.relative_to(src).as_posix()
        for path in src.rglob("*.py")
        if "sklearn.utils._param_validation" in path.read_text(encoding="utf-8")
    }
    assert borrowers == {"_checks.py"}


def test_check_number_uses_the_constraints_estimators_declare():
    from handtool._checks import Interval as HandtoolInterval
    from handtool._checks import check_number, check_option

    assert HandtoolInterval is Interval
    assert check_number("n", 3, low=1, inclusive=True, integer=True) == 3
    for bad in (0, 1.5, True, float("nan"), "3"):
        with pytest.raises(ValueError, match=f"n={bad!r} must be an integer >= 1"):
            check_number("n", bad, low=1, inclusive=True, integer=True)
    with pytest.raises(ValueError, match=r"rate=inf must be a finite number > 0\."):
        check_number("rate", float("inf"))
    with pytest.raises(ValueError, match=r"mode='c' must be one of \['a', 'b'\]"):
        check_option("mode", "c", ["a", "b"])
    with pytest.raises(ValueError, match=r"flag=1 must be one of \[True, False\]"):
        check_option("flag", 1, [True, False])  # 1 == True, but not a bool
