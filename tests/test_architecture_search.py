"""ArchitectureSearchCV: scikit-learn's search conventions, and scores of separate fits."""

from __future__ import annotations

import threading
import warnings

import joblib
import numpy as np
import pytest
import sklearn
import torch
from sklearn.base import clone
from sklearn.exceptions import FitFailedWarning
from sklearn.linear_model import Ridge
from sklearn.model_selection import GridSearchCV, GroupKFold, KFold
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler

from handtool.estimators import make_study_pipeline
from handtool.model_selection import (
    ArchitectureSearchCV,
    PredictTimeScorer,
    SessionScorer,
    search_grid,
    study_scoring,
)

torch.set_num_threads(1)

GRID = {"regressor__model__n_layers": [1, 2], "regressor__model__n_units": [4, 8]}


def _dfnn(**kw):
    return make_study_pipeline("dfnn", **{"max_epochs": 2, "random_state": 0, **kw})


@pytest.fixture(scope="module")
def searched(search_data):
    """The same grid through ArchitectureSearchCV and through GridSearchCV."""
    X, y, groups = search_data
    kw = {
        "scoring": study_scoring(step_time=False),
        "refit": "rmse",
        "cv": GroupKFold(n_splits=2),
    }
    ours = ArchitectureSearchCV(_dfnn(), GRID, **kw).fit(X, y, groups=groups)
    theirs = GridSearchCV(_dfnn(), GRID, **kw).fit(X, y, groups=groups)
    return ours, theirs


def test_cv_results_has_gridsearchcvs_keys_and_scores(searched):
    ours, theirs = searched
    assert sorted(ours.cv_results_) == sorted(theirs.cv_results_)
    assert ours.cv_results_["params"] == theirs.cv_results_["params"]
    for key in ("split0_test_rmse", "split1_test_rmse", "mean_test_r2"):
        # Every (candidate, fold) trained as a separate fit with its seed would.
        np.testing.assert_allclose(
            ours.cv_results_[key], theirs.cv_results_[key], rtol=1e-4
        )
    np.testing.assert_array_equal(
        ours.cv_results_["rank_test_rmse"], theirs.cv_results_["rank_test_rmse"]
    )
    assert np.all(ours.cv_results_["mean_fit_time"] > 0)
    assert np.all(ours.cv_results_["mean_score_time"] > 0)
    assert ours.n_splits_ == 2 and ours.multimetric_
    assert ours.best_params_ == theirs.best_params_
    assert ours.best_index_ == theirs.best_index_
    assert ours.best_score_ == pytest.approx(theirs.best_score_, rel=1e-4)
    assert sorted(ours.scorer_) == ["predict_us", "r2", "rmse"]
    layers, units, grid = search_grid(ours, "rmse")
    assert (layers, units) == ([1, 2], [4, 8]) and np.isfinite(grid).all()


def test_the_best_estimator_predicts_scores_and_steps(searched, search_data):
    from handtool.streaming import make_stepper

    X, y, _ = search_data
    ours, theirs = searched
    np.testing.assert_allclose(
        ours.predict(X), ours.best_estimator_.predict(X), rtol=1e-12
    )
    np.testing.assert_allclose(ours.predict(X), theirs.predict(X), rtol=1e-4, atol=1e-6)
    # score is the refit scorer's (minus the mean RMSE over the outputs).
    rmse = np.sqrt(np.mean((ours.predict(X) - y) ** 2, axis=0))
    assert ours.score(X, y) == pytest.approx(-rmse.mean(), rel=1e-6)
    assert ours.refit_time_ > 0 and ours.n_features_in_ == 5
    stepper = make_stepper(ours)
    np.testing.assert_allclose(stepper.step(X[0]), ours.predict(X[:1])[0], rtol=1e-9)


def test_refit_false_str_and_callable(search_data):
    X, y, groups = search_data
    scoring = {"rmse": "neg_root_mean_squared_error", "r2": "r2"}

    def search(refit, scoring=scoring):
        return ArchitectureSearchCV(
            _dfnn(max_epochs=1),
            {"regressor__model__n_units": [2, 4]},
            scoring=scoring,
            refit=refit,
            cv=GroupKFold(n_splits=2),
        ).fit(X, y, groups=groups)

    off = search(False)
    assert not hasattr(off, "best_estimator_") and not hasattr(off, "best_index_")
    with pytest.raises(AttributeError):
        off.predict(X)
    by_r2 = search("r2")
    assert by_r2.best_index_ == int(np.argmax(by_r2.cv_results_["mean_test_r2"]))
    assert by_r2.best_score_ == pytest.approx(by_r2.cv_results_["mean_test_r2"].max())
    picked = search(lambda results: 1)
    assert picked.best_index_ == 1 and not hasattr(picked, "best_score_")
    assert picked.best_params_ == {"regressor__model__n_units": 4}
    with pytest.raises(ValueError, match="refit must be set to a scorer key"):
        search(True)
    single = search(True, scoring="r2")
    assert not single.multimetric_ and "mean_test_score" in single.cv_results_


@pytest.mark.parametrize("search_class", [ArchitectureSearchCV, GridSearchCV])
def test_groups_reach_the_splitter_the_lstm_and_the_scorers(search_data, search_class):
    # The same routing through the engine's batch and through sklearn's own
    # search (one fit per candidate and fold), timing scorer included.
    X, y, groups = search_data
    seen = []

    class Recording(SessionScorer):
        def __call__(self, estimator, X, y, groups=None, **kwargs):
            seen.append(None if groups is None else np.unique(groups).tolist())
            return super().__call__(estimator, X, y, groups=groups, **kwargs)

    with sklearn.config_context(enable_metadata_routing=True):
        # Built with routing on: the LSTM requests groups for fit and predict.
        model = make_study_pipeline(
            "lstm",
            n_units=4,
            sequence_length=10,
            burn_in=2,
            max_epochs=1,
            random_state=0,
        )
        search = search_class(
            model,
            {"regressor__model__n_units": [2, 4]},
            scoring={"rmse": Recording(), "predict_us": PredictTimeScorer()},
            refit="rmse",
            cv=GroupKFold(n_splits=2),
        ).fit(X, y, groups=groups)
    # Every test fold is two whole sessions, and the scorer got their ids.
    assert len(seen) == 4 and all(len(s) == 2 for s in seen)
    assert sorted(np.concatenate(seen[:2]).tolist()) == [0, 1, 2, 3]
    assert search.best_estimator_.regressor_.named_steps["model"].n_sessions_ == 4
    with pytest.raises(ValueError, match="groups"):
        search_class(_dfnn(), GRID, cv=GroupKFold(2)).fit(X, y)


def test_bad_parameters_raise_or_score_as_error_score(search_data):
    X, y, _ = search_data
    with pytest.raises(ValueError, match="Invalid parameter 'n_unit'"):
        ArchitectureSearchCV(_dfnn(), {"regressor__model__n_unit": [4]}, cv=2).fit(X, y)
    bad = {"regressor__model__n_units": [0, 4]}
    with pytest.raises(ValueError, match="n_units"):
        ArchitectureSearchCV(_dfnn(), bad, cv=2, error_score="raise").fit(X, y)
    with pytest.warns(FitFailedWarning, match="2 fits failed out of a total of 4"):
        search = ArchitectureSearchCV(_dfnn(), bad, cv=2).fit(X, y)
    scores = search.cv_results_["mean_test_score"]
    assert np.isnan(scores[0]) and np.isfinite(scores[1]) and search.best_index_ == 1
    with pytest.raises(ValueError, match="All the 2 fits failed"):
        ArchitectureSearchCV(_dfnn(), {"regressor__model__n_units": [0]}, cv=2).fit(
            X, y
        )
    with pytest.raises(ValueError, match="param_grid"):
        ArchitectureSearchCV(_dfnn(), "n_units", cv=2).fit(X, y)


def test_estimators_that_are_not_networks_fit_one_by_one(search_data):
    X, y, _ = search_data
    model = make_pipeline(StandardScaler(), Ridge())
    grid = {"ridge__alpha": [0.1, 10.0, 1000.0]}
    ours = ArchitectureSearchCV(model, grid, cv=KFold(3), return_train_score=True)
    theirs = GridSearchCV(model, grid, cv=KFold(3), return_train_score=True)
    ours.fit(X, y[:, 0])
    theirs.fit(X, y[:, 0])
    for key in ("mean_test_score", "split2_test_score", "mean_train_score"):
        np.testing.assert_allclose(ours.cv_results_[key], theirs.cv_results_[key])
    assert ours.best_params_ == {"ridge__alpha": 0.1}


def test_chunks_group_networks_of_one_kind_and_depth():
    from handtool.model_selection._search import _chunks, _Task

    base = make_study_pipeline("dfnn")
    tasks = [
        _Task(c, s, clone(base).set_params(regressor__model__n_layers=depth), [], [])
        for c, depth in enumerate([2, 1, 2, 1])
        for s in range(2)
    ]
    chunks = _chunks(tasks, 2)
    depths = [
        {t.estimator.get_params()["regressor__model__n_layers"] for t in chunk}
        for chunk in chunks
    ]
    assert depths == [{1}, {2}] and [len(c) for c in chunks] == [4, 4]
    assert len(_chunks(tasks, 100)) == 8 and len(_chunks(tasks, 1)) == 1


_THREADS: set[str] = set()


class _ThreadRecorder(SessionScorer):
    """Notes the thread each fold is scored in (module level: pickled by reference)."""

    def __call__(self, *args, **kwargs):
        _THREADS.add(threading.current_thread().name)
        return super().__call__(*args, **kwargs)


def test_chunks_go_to_the_dask_workers(search_data):
    distributed = pytest.importorskip("distributed")
    X, y, groups = search_data
    _THREADS.clear()
    scoring = {**study_scoring(step_time=False), "where": _ThreadRecorder("r2")}
    with (
        warnings.catch_warnings(),
        distributed.LocalCluster(
            n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster.scheduler_address),
        joblib.parallel_config(backend="dask"),
    ):
        warnings.simplefilter("ignore", DeprecationWarning)
        search = ArchitectureSearchCV(
            _dfnn(),
            GRID,
            scoring=scoring,
            refit="rmse",
            cv=GroupKFold(n_splits=2),
            n_jobs=-1,
        ).fit(X, y, groups=groups)
    assert _THREADS and all("Dask" in name for name in _THREADS), _THREADS
    assert np.isfinite(search.cv_results_["mean_test_rmse"]).all()
    assert search.best_estimator_.n_features_in_ == 5


class _CountingRidge(Ridge):
    """Counts its predict calls (module level: pickled by reference)."""

    calls = 0

    def predict(self, X):
        type(self).calls += 1
        return super().predict(X)


def test_the_scorers_of_a_fold_share_one_predict(search_data):
    X, y, groups = search_data
    _CountingRidge.calls = 0
    grid, kw = {"alpha": [0.1, 1.0]}, {"refit": False, "cv": GroupKFold(n_splits=2)}
    kw["scoring"] = study_scoring(step_time=False)
    ours = ArchitectureSearchCV(_CountingRidge(), grid, **kw).fit(X, y, groups=groups)
    assert _CountingRidge.calls == 2 * 2  # candidates x folds; 3 scorers each
    assert (ours.cv_results_["mean_test_predict_us"] < 0).all()  # timed, not 0
    theirs = GridSearchCV(Ridge(), grid, **kw).fit(X, y, groups=groups)
    for key in ("mean_test_rmse", "split1_test_r2"):
        np.testing.assert_allclose(ours.cv_results_[key], theirs.cv_results_[key])


def test_process_workers_train_the_stacks_as_one_process_does(search_data):
    X, y, groups = search_data
    kw = {"scoring": "neg_mean_squared_error", "refit": False, "cv": GroupKFold(2)}
    serial = ArchitectureSearchCV(_dfnn(), GRID, **kw).fit(X, y, groups=groups)
    parallel = ArchitectureSearchCV(_dfnn(), GRID, n_jobs=2, **kw)
    parallel.fit(X, y, groups=groups)
    for k in range(2):
        key = f"split{k}_test_score"
        np.testing.assert_array_equal(
            parallel.cv_results_[key], serial.cv_results_[key]
        )
