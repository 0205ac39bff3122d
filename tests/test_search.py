"""Architecture search over n_layers x n_units: loky, dask, timings, session scoring."""

from __future__ import annotations

import threading

import joblib
import numpy as np
import pytest
import torch
from sklearn.model_selection import GridSearchCV, GroupKFold

from handtool.estimators import LSTMRegressor, make_study_pipeline
from handtool.model_selection import (
    PredictTimeScorer,
    SessionScorer,
    StepTimeScorer,
    search_grid,
    search_table,
    study_scoring,
)

torch.set_num_threads(1)

GRID = {"regressor__model__n_layers": [1, 2], "regressor__model__n_units": [4, 8]}


def _search(n_jobs, **kw):
    return GridSearchCV(
        make_study_pipeline("dfnn", max_epochs=2, random_state=0),
        GRID,
        scoring=study_scoring(),
        refit="rmse",
        cv=GroupKFold(n_splits=2),
        n_jobs=n_jobs,
        **kw,
    )


def _check_results(search):
    table = search_table(search)
    assert sorted(table["n_layers"].tolist()) == [1, 1, 2, 2]
    for column in ("rmse", "predict_us", "step_us", "fit_s", "mean_test_r2"):
        assert table[column].shape == (4,)
    assert np.all(table["rmse"] > 0) and np.all(table["predict_us"] > 0)
    assert np.all(table["step_us"] > 0) and np.all(table["fit_s"] > 0)
    layers, units, grid = search_grid(search, "rmse")
    assert (layers, units) == ([1, 2], [4, 8])
    i = table["n_layers"].tolist().index(2)
    assert grid[layers.index(2), units.index(table["n_units"][i])] == pytest.approx(
        table["rmse"][i]
    )
    return table


def test_search_in_loky_workers(search_data):
    X, y, groups = search_data
    search = _search(n_jobs=-1).fit(X, y, groups=groups)
    _check_results(search)
    serial = _search(n_jobs=None).fit(X, y, groups=groups)
    # One torch thread per worker and seeded fits: the workers agree with a serial run.
    np.testing.assert_allclose(
        search.cv_results_["mean_test_rmse"],
        serial.cv_results_["mean_test_rmse"],
        rtol=1e-9,
    )


_THREADS: set[str] = set()


class _ThreadRecorder(SessionScorer):
    """Notes the thread each candidate is scored in (module level: pickled by reference)."""

    def __call__(self, *args, **kwargs):
        _THREADS.add(threading.current_thread().name)
        return super().__call__(*args, **kwargs)


def test_search_on_a_dask_cluster(search_data):
    distributed = pytest.importorskip("distributed")
    X, y, groups = search_data
    _THREADS.clear()
    scoring = {**study_scoring(), "where": _ThreadRecorder("r2")}
    # Two worker threads: with one, joblib sees a single worker and runs the
    # search in the calling thread, which would test nothing.
    with (
        distributed.LocalCluster(
            n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster.scheduler_address),
        joblib.parallel_backend("dask"),
    ):
        search = _search(n_jobs=-1).set_params(scoring=scoring).fit(X, y, groups=groups)
    _check_results(search)
    assert _THREADS and all("Dask" in name for name in _THREADS), _THREADS


def test_session_scorer_passes_groups_to_the_lstm(search_data):
    X, y, groups = search_data
    model = make_study_pipeline(
        "lstm", n_units=4, sequence_length=10, burn_in=2, max_epochs=2, random_state=0
    )
    model.fit(X, y, model__groups=groups)
    scorer = SessionScorer("neg_mean_squared_error")
    by_session = scorer(model, X, y, groups=groups)
    expected = -np.mean((model.predict(X, groups=groups) - y) ** 2)
    assert by_session == pytest.approx(expected)
    assert scorer(model, X, y) == pytest.approx(-np.mean((model.predict(X) - y) ** 2))
    assert by_session != pytest.approx(scorer(model, X, y))
    # A model that takes no groups at predict is scored plainly.
    dfnn = make_study_pipeline("dfnn", max_epochs=1, random_state=0).fit(X, y)
    assert scorer(dfnn, X, y, groups=groups) == pytest.approx(scorer(dfnn, X, y))


def test_timing_scorers(search_data):
    X, y, groups = search_data
    model = LSTMRegressor(
        n_units=4, sequence_length=10, burn_in=2, max_epochs=1, random_state=0
    )
    model.fit(X, y, groups=groups)
    assert PredictTimeScorer()(model, X, y, groups=groups) < 0
    assert StepTimeScorer(n_steps=20, warmup=5)(model, X, y) < 0
    assert np.isnan(StepTimeScorer(n_steps=20, warmup=5)(model, X[:3], y[:3]))
    assert repr(StepTimeScorer()) == "StepTimeScorer(n_steps=200, warmup=20)"


def test_search_grid_names_its_columns(search_data):
    X, y, groups = search_data
    search = GridSearchCV(
        make_study_pipeline("dfnn", max_epochs=1, random_state=0),
        {"regressor__model__n_units": [2, 4]},
        scoring="neg_mean_absolute_error",
        cv=GroupKFold(n_splits=2),
    ).fit(X, y, groups=groups)
    table = search_table(search)
    assert "mean_test_score" in table
    with pytest.raises(KeyError, match="'n_layers' is not a column"):
        search_grid(search, "mean_test_score")
    units, _ones, grid = search_grid(
        search, "mean_test_score", rows="n_units", cols="n_units"
    )
    assert units == [2, 4] and np.isnan(grid[0, 1]) and np.isfinite(grid[0, 0])


def test_search_table_with_grids_of_different_parameters():
    import warnings

    from sklearn.linear_model import Ridge
    from sklearn.model_selection import GridSearchCV
    from sklearn.pipeline import make_pipeline
    from sklearn.tree import DecisionTreeRegressor

    from handtool.model_selection import search_table

    rng = np.random.default_rng(0)
    X = rng.normal(size=(60, 3))
    grids = [
        {"ridge": [Ridge()], "ridge__alpha": [0.1, 1.0]},
        {"ridge": [DecisionTreeRegressor()], "ridge__max_depth": [2]},
    ]
    search = GridSearchCV(make_pipeline(Ridge()), grids, cv=3).fit(X, X[:, 0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        table = search_table(search)
    assert table["alpha"].tolist() == [0.1, 1.0, None]
    assert table["max_depth"].tolist() == [None, None, 2]
