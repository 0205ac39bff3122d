"""Helpers for the architecture search: session-aware and timing scorers, results tables.

scikit-learn's :class:`~sklearn.model_selection.GridSearchCV` does the search
(``n_jobs=-1`` with loky, or a dask cluster through joblib's dask backend);
this module adds what the study's "error and time versus l and n" figure
needs:

- :class:`SessionScorer` passes the test fold's session ids to ``predict``
  (with metadata routing enabled), so an :class:`~handtool.estimators.LSTMRegressor`
  restarts its state at every session instead of running on across them;
- :class:`PredictTimeScorer` and :class:`StepTimeScorer` record each
  candidate's prediction cost per sample in ``cv_results_`` (batch
  ``predict``, and the real-time stepper's one-row latency);
- :func:`study_scoring` bundles them with the wrap-aware RMSE;
- :func:`search_table` and :func:`search_grid` turn ``cv_results_`` into
  columns per candidate and an (n_layers x n_units) grid for plotting.

Examples
--------
>>> import numpy as np
>>> from sklearn.model_selection import GridSearchCV, GroupKFold
>>> from handtool.estimators import make_study_pipeline
>>> from handtool.model_selection import search_grid, study_scoring
>>> rng = np.random.default_rng(0)
>>> X = rng.normal(size=(240, 4)); y = np.c_[X[:, 0], X[:, 1] * X[:, 2]]
>>> groups = np.repeat(np.arange(4), 60)
>>> search = GridSearchCV(
...     make_study_pipeline("dfnn", max_epochs=3, random_state=0),
...     {"regressor__model__n_layers": [1, 2], "regressor__model__n_units": [4, 8]},
...     scoring=study_scoring(step_time=False), refit="rmse", cv=GroupKFold(2),
... ).fit(X, y, groups=groups)
>>> layers, units, rmse = search_grid(search, "mean_test_rmse")
>>> layers, units, rmse.shape
([1, 2], [4, 8], (2, 2))
"""

from __future__ import annotations

import time
from inspect import signature

import numpy as np
import sklearn
from sklearn.metrics import check_scoring, make_scorer
from sklearn.utils.metadata_routing import MetadataRequest, get_routing_for_object

from .estimators import final_estimator
from .metrics import rmse_per_output

__all__ = [
    "PredictTimeScorer",
    "SessionScorer",
    "StepTimeScorer",
    "search_grid",
    "search_table",
    "study_scoring",
]


def _predict_takes_groups(estimator) -> bool:
    """Whether ``estimator.predict(X, groups=...)`` hands the groups to a consumer."""
    if sklearn.get_config()["enable_metadata_routing"]:
        try:
            return bool(
                get_routing_for_object(estimator).consumes("predict", ["groups"])
            )
        except (AttributeError, TypeError, ValueError):
            return False
    final = final_estimator(estimator)
    predict = getattr(final, "predict", None)
    return predict is not None and "groups" in signature(predict).parameters


class _WithGroups:
    """``estimator`` whose ``predict(X)`` is ``estimator.predict(X, groups=groups)``."""

    def __init__(self, estimator, groups):
        self._estimator = estimator
        self._groups = groups

    def predict(self, X):
        return self._estimator.predict(X, groups=self._groups)

    def __getattr__(self, name):
        return getattr(self._estimator, name)


def _request_groups(owner: str) -> MetadataRequest:
    request = MetadataRequest(owner=owner)
    request.score.add_request(param="groups", alias=True)
    return request


class SessionScorer:
    """An sklearn scorer that passes the test rows' session ids to ``predict``.

    Needed for :class:`~handtool.estimators.LSTMRegressor` in a search: with
    metadata routing enabled, ``GridSearchCV(..., scoring=SessionScorer(...))
    .fit(X, y, groups=g)`` routes the test fold's ``groups`` here, and they are
    passed to ``predict`` when the model consumes them (the LSTM restarts its
    state at each session). For models that do not take groups at predict,
    and when no groups arrive, it is the plain scorer.

    Parameters
    ----------
    scoring : str or callable, default="neg_root_mean_squared_error"
        Any sklearn scoring name or scorer.

    Examples
    --------
    >>> from handtool.model_selection import SessionScorer
    >>> SessionScorer("r2")
    SessionScorer('r2')
    """

    def __init__(self, scoring="neg_root_mean_squared_error"):
        self.scoring = scoring
        self._scorer = check_scoring(None, scoring=scoring)

    def __call__(self, estimator, X, y, groups=None, **kwargs):
        if groups is not None and _predict_takes_groups(estimator):
            estimator = _WithGroups(estimator, groups)
        return self._scorer(estimator, X, y, **kwargs)

    def get_metadata_routing(self):
        """Request ``groups`` for scoring (see sklearn's metadata routing)."""
        return _request_groups(type(self).__name__)

    def _accept_sample_weight(self) -> bool:
        accept = getattr(self._scorer, "_accept_sample_weight", None)
        return bool(accept()) if accept is not None else False

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.scoring!r})"


class PredictTimeScorer:
    """Negative wall time of ``predict`` per sample, in microseconds, as a score.

    Negative so that greater is better, as sklearn's scorers are; in
    ``cv_results_`` the column ``mean_test_<name>`` is then minus the mean
    microseconds per predicted row. Session ids are passed to ``predict`` as
    in :class:`SessionScorer`.

    Examples
    --------
    >>> import numpy as np
    >>> from sklearn.linear_model import Ridge
    >>> X, y = np.ones((50, 2)), np.ones(50)
    >>> bool(PredictTimeScorer()(Ridge().fit(X, y), X, y) < 0)
    True
    """

    def __call__(self, estimator, X, y=None, groups=None, **kwargs):
        if groups is not None and _predict_takes_groups(estimator):
            estimator = _WithGroups(estimator, groups)
        start = time.perf_counter()
        estimator.predict(X)
        elapsed = time.perf_counter() - start
        return -1e6 * elapsed / max(len(X), 1)

    def get_metadata_routing(self):
        """Request ``groups`` for scoring (see sklearn's metadata routing)."""
        return _request_groups(type(self).__name__)

    def _accept_sample_weight(self) -> bool:
        return False

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class StepTimeScorer:
    """Negative median one-row latency of the real-time stepper, in microseconds.

    Builds :func:`handtool.streaming.make_stepper` of the fitted candidate
    and steps through up to ``n_steps`` test rows (after ``warmup`` rows):
    the cost per command in the live loop, which for an LSTM differs from
    batch ``predict`` per row.

    Parameters
    ----------
    n_steps : int, default=200
        Rows timed.
    warmup : int, default=20
        Rows stepped before timing.

    Examples
    --------
    >>> import numpy as np
    >>> from sklearn.linear_model import Ridge
    >>> X, y = np.random.default_rng(0).normal(size=(100, 3)), np.zeros(100)
    >>> bool(StepTimeScorer(n_steps=50)(Ridge().fit(X, y), X) < 0)
    True
    """

    def __init__(self, n_steps=200, warmup=20):
        self.n_steps = n_steps
        self.warmup = warmup

    def __call__(self, estimator, X, y=None, **kwargs):
        from .streaming import make_stepper

        return -step_time_us(make_stepper(estimator), X, self.n_steps, self.warmup)

    def _accept_sample_weight(self) -> bool:
        return False

    def __repr__(self) -> str:
        return f"{type(self).__name__}(n_steps={self.n_steps}, warmup={self.warmup})"


def step_time_us(stepper, X, n_steps=200, warmup=20) -> float:
    """Median time of one ``stepper.step(row)``, microseconds, over rows of X (private).

    Steps ``warmup`` rows untimed, then times up to ``n_steps`` more; NaN
    when X has no row left to time. Used by :class:`StepTimeScorer` and the
    report.
    """
    rows = np.ascontiguousarray(np.asarray(X, dtype=np.float64)[: warmup + n_steps])
    times = np.empty(max(len(rows) - warmup, 0))
    clock = time.perf_counter_ns
    for i, row in enumerate(rows):
        t0 = clock()
        stepper.step(row)
        if i >= warmup:
            times[i - warmup] = clock() - t0
    return float(np.median(times)) / 1e3 if len(times) else float("nan")


def _neg_mean_angular_rmse(y_true, y_pred):
    return -float(np.mean(rmse_per_output(y_true, y_pred)))


def study_scoring(*, predict_time=True, step_time=True):
    """The study's scores for ``GridSearchCV(scoring=...)``, with ``refit="rmse"``.

    Returns a dict: ``"rmse"`` (minus the mean over outputs of the
    wrap-aware RMSE, degrees), ``"r2"``, and optionally ``"predict_us"`` and
    ``"step_us"`` (minus microseconds per row, see :class:`PredictTimeScorer`
    and :class:`StepTimeScorer`). All pass session ids to ``predict`` when
    metadata routing is enabled.

    Parameters
    ----------
    predict_time : bool, default=True
        Include ``"predict_us"``.
    step_time : bool, default=True
        Include ``"step_us"``.

    Returns
    -------
    scoring : dict of str to scorer

    Examples
    --------
    >>> sorted(study_scoring())
    ['predict_us', 'r2', 'rmse', 'step_us']
    """
    rmse = make_scorer(_neg_mean_angular_rmse)
    scoring = {"rmse": SessionScorer(rmse), "r2": SessionScorer("r2")}
    if predict_time:
        scoring["predict_us"] = PredictTimeScorer()
    if step_time:
        scoring["step_us"] = StepTimeScorer()
    return scoring


def search_table(search) -> dict[str, np.ndarray]:
    """``cv_results_`` as columns per candidate, parameters under their short names.

    ``"regressor__model__n_layers"`` becomes ``"n_layers"`` (when the short
    name is unambiguous). Negative error and time scores (``mean_test_rmse``,
    ``mean_test_predict_us``, ``mean_test_step_us``, any ``neg_*``) are also
    given positive, as ``rmse``, ``predict_us``, ``step_us``, and the fit
    time per candidate as ``fit_s``.

    Parameters
    ----------
    search : fitted GridSearchCV or RandomizedSearchCV

    Returns
    -------
    table : dict of str to ndarray
        One entry per candidate in each column.

    Examples
    --------
    >>> import numpy as np
    >>> from sklearn.linear_model import Ridge
    >>> from sklearn.model_selection import GridSearchCV
    >>> from sklearn.pipeline import make_pipeline
    >>> X = np.random.default_rng(0).normal(size=(60, 3)); y = X @ [1.0, 2.0, 0.0]
    >>> search = GridSearchCV(
    ...     make_pipeline(Ridge()), {"ridge__alpha": [0.1, 10.0]}, cv=3,
    ...     scoring={"rmse": "neg_root_mean_squared_error"}, refit="rmse",
    ... ).fit(X, y)
    >>> table = search_table(search)
    >>> table["alpha"].tolist(), bool(table["rmse"][0] < table["rmse"][1])
    ([0.1, 10.0], True)
    """
    results = search.cv_results_
    table: dict[str, np.ndarray] = {}
    params = [k[len("param_") :] for k in results if k.startswith("param_")]
    shorts = [p.rsplit("__", 1)[-1] for p in params]
    for full, short in zip(params, shorts, strict=True):
        name = short if shorts.count(short) == 1 else full
        # A parameter that only some candidates have is masked elsewhere: None.
        column = np.ma.MaskedArray(results[f"param_{full}"])
        mask = np.ma.getmaskarray(column)
        data = np.asarray(column.data.tolist(), dtype=object if mask.any() else None)
        table[name] = np.where(mask, None, data) if mask.any() else data
    table["fit_s"] = np.asarray(results["mean_fit_time"])
    table["score_s"] = np.asarray(results["mean_score_time"])
    for key, value in results.items():
        if key.startswith("mean_test_"):
            metric = key[len("mean_test_") :]
            table[key] = np.asarray(value)
            if metric in ("rmse", "predict_us", "step_us"):
                table[metric] = -np.asarray(value)
            elif metric.startswith("neg_"):
                table[metric[len("neg_") :]] = -np.asarray(value)
        elif key.startswith(("std_test_", "rank_test_")):
            table[key] = np.asarray(value)
    return table


def search_grid(search, value="mean_test_score", *, rows="n_layers", cols="n_units"):
    """One ``cv_results_`` column as a (rows x cols) grid, e.g. error over l x n.

    Parameters
    ----------
    search : fitted GridSearchCV
    value : str, default="mean_test_score"
        A column of :func:`search_table` (e.g. ``"rmse"``, ``"step_us"``,
        ``"fit_s"``, ``"mean_test_rmse"``).
    rows, cols : str, default="n_layers", "n_units"
        Short parameter names for the two axes.

    Returns
    -------
    row_values : list
    col_values : list
    grid : ndarray of shape (len(row_values), len(col_values))
        NaN where the search had no such candidate; where several candidates
        share a cell (other parameters varied), their mean.

    Examples
    --------
    >>> import numpy as np
    >>> from sklearn.model_selection import GridSearchCV
    >>> from sklearn.tree import DecisionTreeRegressor
    >>> X = np.random.default_rng(0).normal(size=(60, 2)); y = X[:, 0]
    >>> search = GridSearchCV(
    ...     DecisionTreeRegressor(random_state=0),
    ...     {"max_depth": [1, 4], "min_samples_leaf": [1, 5]}, cv=2,
    ...     scoring={"neg_mae": "neg_mean_absolute_error"}, refit="neg_mae",
    ... ).fit(X, y)
    >>> rows, cols, mae = search_grid(search, "mae", rows="max_depth", cols="min_samples_leaf")
    >>> rows, cols, mae.shape, bool(mae[1].min() < mae[0].min())
    ([1, 4], [1, 5], (2, 2), True)
    """
    table = search_table(search)
    for name in (rows, cols, value):
        if name not in table:
            raise KeyError(
                f"{name!r} is not a column of the search; have {sorted(table)!r}."
            )
    r_vals = sorted(set(table[rows].tolist()))
    c_vals = sorted(set(table[cols].tolist()))
    total = np.zeros((len(r_vals), len(c_vals)))
    count = np.zeros_like(total)
    for r, c, v in zip(table[rows], table[cols], table[value], strict=True):
        i, j = r_vals.index(r), c_vals.index(c)
        total[i, j] += float(v)
        count[i, j] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        grid = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    return r_vals, c_vals, grid
