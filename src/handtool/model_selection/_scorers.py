"""The search's scorers: session-aware RMSE and r2, prediction and step times."""

from __future__ import annotations

import time
from inspect import signature
from typing import Any

import numpy as np
import sklearn
from sklearn.metrics import check_scoring, make_scorer
from sklearn.utils.metadata_routing import MetadataRequest, get_routing_for_object

from ..estimators import final_estimator
from ..metrics import rmse_per_output

__all__ = [
    "PredictTimeScorer",
    "SessionScorer",
    "StepTimeScorer",
    "study_scoring",
]


def _predict_takes_groups(estimator) -> bool:
    """Whether ``estimator.predict(X, groups=...)`` hands the groups to a consumer."""
    estimator = _unwrapped(estimator)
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


class CachedPredictions:
    """``estimator`` whose ``predict`` runs once per input (private to the search).

    A search scores each fold with several scorers, each calling
    ``predict`` on the same test rows; for an LSTM that is most of the
    scoring time. The first call per (X, keyword arguments) is run and
    timed, later ones get a copy of its result; :class:`PredictTimeScorer`
    reports the timed call.
    """

    def __init__(self, estimator):
        self._estimator = estimator
        self._calls: list[tuple[Any, dict, np.ndarray, float]] = []

    def _find(self, X, kwargs) -> tuple[Any, dict, np.ndarray, float] | None:
        for call in self._calls:
            X0, kw0 = call[0], call[1]
            if (
                X0 is X
                and kw0.keys() == kwargs.keys()
                and all(_same(kw0[k], kwargs[k]) for k in kwargs)
            ):
                return call
        return None

    def predict(self, X, **kwargs):
        call = self._find(X, kwargs)
        if call is None:
            start = time.perf_counter()
            pred = self._estimator.predict(X, **kwargs)
            call = (X, kwargs, pred, time.perf_counter() - start)
            self._calls.append(call)
        return np.array(call[2], copy=True)

    def predict_seconds(self, X, kwargs) -> float | None:
        """Seconds the real ``predict`` on X took, None if it has not run."""
        call = self._find(X, kwargs)
        return None if call is None else call[3]

    def __getattr__(self, name):
        return getattr(self._estimator, name)


def _same(a, b) -> bool:
    if a is b:
        return True
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (
            np.shape(a) == np.shape(b)
            and np.asarray(a).dtype == np.asarray(b).dtype
            and bool(np.array_equal(a, b))
        )
    return False


def _unwrapped(estimator):
    """The estimator inside the search's and the scorers' wrappers."""
    while isinstance(estimator, CachedPredictions | _WithGroups):
        estimator = estimator._estimator
    return estimator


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
        cached = estimator if isinstance(estimator, CachedPredictions) else None
        kw = {}
        if groups is not None and _predict_takes_groups(estimator):
            estimator, kw = _WithGroups(estimator, groups), {"groups": groups}
        start = time.perf_counter()
        estimator.predict(X)
        elapsed = time.perf_counter() - start
        if cached is not None:  # the predictions may have been made before
            elapsed = cached.predict_seconds(X, kw)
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
        from ..streaming import make_stepper

        stepper = make_stepper(_unwrapped(estimator))
        return -step_time_us(stepper, X, self.n_steps, self.warmup)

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
