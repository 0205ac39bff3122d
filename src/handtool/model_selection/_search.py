"""ArchitectureSearchCV: a grid search whose networks train together, as one batch."""

from __future__ import annotations

import time
from collections import defaultdict
from itertools import pairwise, product
from traceback import format_exc, format_exception
from typing import Any

import numpy as np
from joblib import effective_n_jobs
from sklearn.base import _fit_context, clone, is_classifier
from sklearn.metrics._scorer import _MultimetricScorer
from sklearn.model_selection import ParameterGrid, check_cv
from sklearn.model_selection._search import BaseSearchCV
from sklearn.model_selection._validation import (
    _insert_error_scores,
    _score,
    _warn_or_raise_about_fit_failures,
)
from sklearn.utils import get_tags
from sklearn.utils.metaestimators import _safe_split
from sklearn.utils.parallel import Parallel, delayed
from sklearn.utils.validation import _check_method_params, indexable

from ..estimators import collect_fits, final_estimator, fit_pending
from ._scorers import CachedPredictions

__all__ = ["ArchitectureSearchCV"]


class _Task:
    """One (candidate, fold): its estimator, its pending jobs, where it scores."""

    __slots__ = (
        "candidate",
        "error",
        "estimator",
        "fit_time",
        "jobs",
        "split",
        "test",
        "train",
    )

    def __init__(self, candidate, split, estimator, train, test) -> None:
        self.candidate = candidate
        self.split = split
        self.estimator = estimator
        self.train = train
        self.test = test
        self.jobs: list[Any] = []
        self.fit_time = 0.0
        self.error: str | None = None


def _batch_key(task: _Task) -> tuple[str, int]:
    """Tasks that likely stack together sort next to each other (kind, depth)."""
    final = final_estimator(task.estimator)
    return type(final).__name__, int(getattr(final, "n_layers", 0) or 0)


def _chunks(tasks: list[_Task], n_chunks: int) -> list[list[_Task]]:
    """Contiguous runs of the tasks sorted by batch key, of about equal size."""
    tasks = sorted(tasks, key=_batch_key)
    n_chunks = max(1, min(n_chunks, len(tasks)))
    bounds = np.linspace(0, len(tasks), n_chunks + 1).round().astype(int)
    return [tasks[a:b] for a, b in pairwise(bounds) if b > a]


def _local() -> bool:
    """Whether joblib's active backend runs on this machine's processes (loky's).

    Then a search trains one batch here and spreads its stacks over the
    worker processes; other backends (dask) get chunks of the tasks, each
    fitted, trained and scored where it runs.
    """
    from joblib.parallel import get_active_backend

    backend, _ = get_active_backend()
    return type(backend).__name__ in ("LokyBackend", "MultiprocessingBackend")


def _fit_tasks(tasks, X, y, fit_params, error_score) -> list[Any]:
    """Fit every task inside collect_fits: preprocessing done, networks pending."""
    with collect_fits() as jobs:
        for task in tasks:
            estimator = task.estimator
            params = _check_method_params(X, params=fit_params, indices=task.train)
            X_train, y_train = _safe_split(estimator, X, y, task.train)
            before = len(jobs)
            start = time.perf_counter()
            try:
                if y_train is None:
                    estimator.fit(X_train, **params)
                else:
                    estimator.fit(X_train, y_train, **params)
            except Exception:
                if error_score == "raise":
                    raise
                task.error = format_exc()
            task.fit_time = time.perf_counter() - start
            task.jobs = list(jobs[before:])
    return [job for task in tasks for job in task.jobs]


def _run_chunk(
    tasks,
    X,
    y,
    fit_params,
    scorer,
    score_params,
    return_train_score,
    error_score,
    n_jobs=None,
) -> list[dict[str, Any]]:
    """Fit a chunk's tasks, train their networks together, score every task.

    Runs where the chunk was sent (this process, a joblib worker, a dask
    worker); only the scores come back. ``n_jobs``: the chunk's stacks are
    trained in that many worker processes (:func:`fit_pending`).
    """
    jobs = _fit_tasks(tasks, X, y, fit_params, error_score)
    start = time.perf_counter()
    # errors="record": a network that fails keeps its exception, the others train.
    errors = "raise" if error_score == "raise" else "record"
    fit_pending(jobs, errors=errors, n_jobs=n_jobs)
    for task in tasks:
        failed = [job.error for job in task.jobs if job.error is not None]
        if failed and task.error is None:
            task.error = "".join(format_exception(failed[0]))
    share = (time.perf_counter() - start) / max(len(jobs), 1)
    return [
        _score_task(
            task,
            X,
            y,
            scorer,
            score_params,
            return_train_score,
            error_score,
            share * len(task.jobs),
        )
        for task in tasks
    ]


def _error_scores(scorer, error_score):
    if isinstance(scorer, _MultimetricScorer):
        return dict.fromkeys(scorer._scorers, error_score)
    return error_score


def _score_task(
    task, X, y, scorer, score_params, return_train_score, error_score, train_time
) -> dict[str, Any]:
    """sklearn's ``_fit_and_score`` result of one task whose fit is done."""
    result: dict[str, Any] = {
        "fit_error": task.error,
        "n_test_samples": len(task.test),
        "fit_time": task.fit_time + train_time,
        "score_time": 0.0,
    }
    if task.error is not None:
        result["test_scores"] = _error_scores(scorer, error_score)
        if return_train_score:
            result["train_scores"] = _error_scores(scorer, error_score)
        return result
    estimator = task.estimator
    # The scorers share one predict per fold (an LSTM's costs what training a
    # few epochs does).
    cached = CachedPredictions(estimator)
    start = time.perf_counter()
    X_test, y_test = _safe_split(estimator, X, y, task.test, task.train)
    params = _check_method_params(X, params=score_params, indices=task.test)
    result["test_scores"] = _score(cached, X_test, y_test, scorer, params, error_score)
    result["score_time"] = time.perf_counter() - start
    if return_train_score:
        X_train, y_train = _safe_split(estimator, X, y, task.train)
        params = _check_method_params(X, params=score_params, indices=task.train)
        result["train_scores"] = _score(
            cached, X_train, y_train, scorer, params, error_score
        )
    return result


class ArchitectureSearchCV(BaseSearchCV):
    """Grid search over network architectures, every (candidate, fold) trained at once.

    scikit-learn's :class:`~sklearn.model_selection.GridSearchCV` interface
    and results (``cv_results_``, ``best_params_``, ``best_estimator_``,
    ``refit``, metadata routing of ``groups`` to the splitter, the
    estimator and the scorers), with one difference in how the fits run:
    every candidate is cloned for every fold and fitted inside
    :func:`handtool.estimators.collect_fits`, so each pipeline fits its
    preprocessing (scalers, target transformers) on its own training fold
    while the torch networks only record what they would train on; then
    :func:`handtool.estimators.fit_pending` trains all those networks
    together, stacked into batched models where their kind allows, and
    every fold is scored. Each candidate trains as it would alone (its own
    seed, data order, early stopping), so its scores are those of a
    separate fit with the same seed, to training noise. Estimators that are
    not torch networks (the baselines) fit one by one as usual.

    Parameters
    ----------
    estimator : estimator
        E.g. :func:`handtool.estimators.make_study_pipeline`.
    param_grid : dict or list of dicts
        As GridSearchCV's: typically ``n_layers``, ``n_units`` and training
        parameters (``max_epochs``, ``lr``, ``batch_size``...) under the
        pipeline's names (``"regressor__model__n_units"``).
    scoring : str, callable, list, tuple, dict or None, default=None
        As GridSearchCV's; :func:`study_scoring` gives the study's scores.
    n_jobs : int or None, default=None
        Parallel training. With joblib's default (process) backend, the
        batch's stacks are trained in this many worker processes (``-1``:
        one per core), the costliest first; preprocessing and scoring run
        here. Under another backend, e.g.
        ``joblib.parallel_config(backend="dask")``, the tasks are cut into
        this many chunks (``-1``: one per dask worker thread), each fitted,
        trained and scored by a worker. ``None``: one batch, in this process.
    refit : bool, str or callable, default=True
        As GridSearchCV's: refit the best candidate on all the data (a
        scorer's name for multi-metric scoring; a callable picks the index).
    cv : int, cross-validation generator or iterable, default=None
        As GridSearchCV's; :class:`~sklearn.model_selection.GroupKFold`
        with ``groups`` holds out whole sessions.
    verbose : int, default=0
        Print the number of fits (> 0).
    pre_dispatch : int or str, default="2*n_jobs"
        As joblib's, for the chunks.
    error_score : "raise" or float, default=nan
        The score of a fit that fails; ``"raise"`` raises. A parameter
        value the estimator rejects fails at once, before any training.
    return_train_score : bool, default=False
        Also score the training folds.

    Attributes
    ----------
    cv_results_ : dict of str to ndarray
        GridSearchCV's keys: ``params``, ``param_<name>``,
        ``split<k>_test_<score>``, ``mean_test_<score>``,
        ``std_test_<score>``, ``rank_test_<score>``, ``mean_fit_time``,
        ``std_fit_time``, ``mean_score_time``, ``std_score_time`` (and
        the train scores with ``return_train_score``). A fit time is the
        candidate's own work (its preprocessing; a non-torch estimator's
        whole fit) plus an equal share of its chunk's training time.
    best_estimator_ : estimator
        The best candidate refitted on all the data (with ``refit``).
    best_score_ : float
        Mean cross-validated score of the best candidate.
    best_params_ : dict
    best_index_ : int
        Row of ``cv_results_`` of the best candidate.
    scorer_ : callable or dict
        The scorer(s) used.
    n_splits_ : int
        Folds.
    refit_time_ : float
        Seconds spent refitting the best candidate.
    multimetric_ : bool
        Whether several scores were computed.

    See Also
    --------
    sklearn.model_selection.GridSearchCV : The same search, one fit at a time.
    study_scoring : The study's scores.
    search_table, search_grid : ``cv_results_`` as columns and as an l x n grid.

    Examples
    --------
    >>> import numpy as np
    >>> from sklearn.model_selection import GroupKFold
    >>> from handtool.estimators import make_study_pipeline
    >>> from handtool.model_selection import ArchitectureSearchCV
    >>> rng = np.random.default_rng(0)
    >>> X = rng.normal(size=(240, 4)); y = np.c_[X[:, 0], X[:, 1] * X[:, 2]]
    >>> groups = np.repeat(np.arange(4), 60)
    >>> search = ArchitectureSearchCV(
    ...     make_study_pipeline("dfnn", max_epochs=3, random_state=0),
    ...     {"regressor__model__n_layers": [1, 2], "regressor__model__n_units": [4, 8]},
    ...     cv=GroupKFold(2), scoring="neg_root_mean_squared_error",
    ... ).fit(X, y, groups=groups)
    >>> sorted(search.best_params_)
    ['regressor__model__n_layers', 'regressor__model__n_units']
    >>> search.cv_results_["split1_test_score"].shape
    (4,)
    """

    _parameter_constraints: dict = {
        **BaseSearchCV._parameter_constraints,
        "param_grid": [dict, list],
    }

    def __init__(
        self,
        estimator,
        param_grid,
        *,
        scoring=None,
        n_jobs=None,
        refit=True,
        cv=None,
        verbose=0,
        pre_dispatch="2*n_jobs",
        error_score=np.nan,
        return_train_score=False,
    ):
        super().__init__(
            estimator=estimator,
            scoring=scoring,
            n_jobs=n_jobs,
            refit=refit,
            cv=cv,
            verbose=verbose,
            pre_dispatch=pre_dispatch,
            error_score=error_score,
            return_train_score=return_train_score,
        )
        self.param_grid = param_grid

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        # A multi-output estimator makes a multi-output search (y stays 2-D).
        inner = get_tags(self.estimator).target_tags
        tags.target_tags.multi_output = inner.multi_output
        tags.target_tags.single_output = inner.single_output
        return tags

    def _run_search(self, evaluate_candidates, *, callback_ctx=None):
        """Every candidate of ``param_grid``, at once."""
        evaluate_candidates(ParameterGrid(self.param_grid))

    def _evaluate(self, base, candidates, splits, X, y, routed, scorer):
        """Every (candidate, fold), in chunks of the batch, maybe on workers."""
        tasks = [
            _Task(c, s, clone(base).set_params(**clone(params, safe=False)), *split)
            for (c, params), (s, split) in product(
                enumerate(candidates), enumerate(splits)
            )
        ]
        if self.n_jobs is None or effective_n_jobs(self.n_jobs) == 1 or _local():
            # One batch here; its stacks (not chunks of tasks) go to the
            # worker processes, the costliest first, so the cores stay busy.
            return _run_chunk(  # per task, in the tasks' (candidate-major) order
                tasks,
                X,
                y,
                routed.estimator.fit,
                scorer,
                routed.scorer.score,
                self.return_train_score,
                self.error_score,
                n_jobs=self.n_jobs,
            )
        chunks = _chunks(tasks, effective_n_jobs(self.n_jobs))
        parallel = Parallel(n_jobs=self.n_jobs, pre_dispatch=self.pre_dispatch)
        scored = parallel(
            delayed(_run_chunk)(
                chunk,
                X,
                y,
                routed.estimator.fit,
                scorer,
                routed.scorer.score,
                self.return_train_score,
                self.error_score,
            )
            for chunk in chunks
        )
        by_task = {
            (task.candidate, task.split): result
            for chunk, results in zip(chunks, scored, strict=True)
            for task, result in zip(chunk, results, strict=True)
        }
        # Candidate-major order, as _format_results reads them.
        return [by_task[t.candidate, t.split] for t in tasks]

    @_fit_context(
        # The estimator is validated by its own fit.
        prefer_skip_nested_validation=False
    )
    def fit(self, X, y=None, **params):
        """Fit every candidate on every fold, the networks as one batch, then refit.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
        y : array-like of shape (n_samples,) or (n_samples, n_outputs), default=None
        **params : dict
            ``groups`` for the splitter (and, with metadata routing
            enabled, for the estimator and the scorers that request it);
            other fit parameters of the estimator, as GridSearchCV takes them.

        Returns
        -------
        self : ArchitectureSearchCV
        """
        scorers, refit_metric = self._get_scorers()
        X, y = indexable(X, y)
        params = _check_method_params(X, params=params)
        routed = self._get_routed_params_for_fit(params)
        cv = check_cv(self.cv, y, classifier=is_classifier(self.estimator))
        self._checked_cv_orig = cv
        self.n_splits_ = cv.get_n_splits(X, y, **routed.splitter.split)
        base = clone(self.estimator)
        all_candidates: list[dict[str, Any]] = []
        all_out: list[dict[str, Any]] = []
        all_more: dict[str, list[Any]] = defaultdict(list)
        results: dict[str, Any] = {}

        def evaluate_candidates(candidate_params, cv=None, more_results=None):
            nonlocal results
            cv = cv or self._checked_cv_orig
            candidates = list(candidate_params)
            splits = list(cv.split(X, y, **routed.splitter.split))
            if len(splits) != self.n_splits_:
                raise ValueError(
                    f"cv.split gave {len(splits)} splits, cv.get_n_splits "
                    f"{self.n_splits_}; the splitter must give what it counts."
                )
            if not candidates or not splits:
                raise ValueError(
                    "No fits were performed: the grid has no candidate or the "
                    "splitter no split."
                )
            if self.verbose > 0:
                print(
                    f"Fitting {len(splits)} folds for each of {len(candidates)} "
                    f"candidates, totalling {len(candidates) * len(splits)} fits"
                )
            out = self._evaluate(base, candidates, splits, X, y, routed, scorers)
            _warn_or_raise_about_fit_failures(out, self.error_score)
            if callable(self.scoring):
                _insert_error_scores(out, self.error_score)
            all_candidates.extend(candidates)
            all_out.extend(out)
            for key, value in (more_results or {}).items():
                all_more[key].extend(value)
            results = self._format_results(
                all_candidates, self.n_splits_, all_out, all_more
            )
            return results

        self._run_search(evaluate_candidates)
        first = all_out[0]["test_scores"]
        self.multimetric_ = isinstance(first, dict)
        if callable(self.scoring) and self.multimetric_:
            self._check_refit_for_multimetric(first)
            refit_metric = self.refit
        if self.refit or not self.multimetric_:
            self.best_index_ = int(
                self._select_best_index(self.refit, refit_metric, results)
            )
            if not callable(self.refit):
                self.best_score_ = float(
                    results[f"mean_test_{refit_metric}"][self.best_index_]
                )
            self.best_params_ = results["params"][self.best_index_]
        if self.refit:
            self.best_estimator_ = clone(base).set_params(
                **clone(self.best_params_, safe=False)
            )
            start = time.perf_counter()
            if y is None:
                self.best_estimator_.fit(X, **routed.estimator.fit)
            else:
                self.best_estimator_.fit(X, y, **routed.estimator.fit)
            self.refit_time_ = time.perf_counter() - start
            if hasattr(self.best_estimator_, "feature_names_in_"):
                self.feature_names_in_ = self.best_estimator_.feature_names_in_
        self.scorer_ = (
            scorers._scorers if isinstance(scorers, _MultimetricScorer) else scorers
        )
        self.cv_results_ = results
        return self
