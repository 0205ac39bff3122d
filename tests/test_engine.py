"""Deferred fits (collect_fits / fit_pending), warm_start and partial_fit."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch
from sklearn.exceptions import NotFittedError
from sklearn.linear_model import LinearRegression
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler

from handtool.estimators import (
    DFNNRegressor,
    LSTMRegressor,
    collect_fits,
    fit_pending,
    make_study_pipeline,
)

torch.set_num_threads(1)

FAST = {
    "dfnn": {"n_units": 8, "max_epochs": 4, "lr": 1e-2, "random_state": 0},
    "lstm": {
        "n_units": 6,
        "sequence_length": 10,
        "burn_in": 3,
        "max_epochs": 3,
        "lr": 1e-2,
        "random_state": 0,
    },
}


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(120, 3))
    y = np.c_[X[:, 0] - X[:, 1], np.tanh(X[:, 2])]
    groups = np.repeat([0, 1, 2], 40)
    return X, y, groups


def _new(kind, **kw):
    cls = DFNNRegressor if kind == "dfnn" else LSTMRegressor
    return cls(**{**FAST[kind], **kw})


def _fit(model, kind, X, y, groups, method="fit"):
    kwargs = {"groups": groups} if kind == "lstm" else {}
    return getattr(model, method)(X, y, **kwargs)


def _predict(model, kind, X, groups):
    return model.predict(X, groups=groups) if kind == "lstm" else model.predict(X)


@pytest.mark.parametrize("kind", ["dfnn", "lstm"])
def test_pending_fits_end_as_direct_fits(kind, data):
    X, y, groups = data
    direct = _fit(_new(kind, validation=0.2), kind, X, y, groups)
    pending = _new(kind, validation=0.2)
    with collect_fits() as jobs:
        assert _fit(pending, kind, X, y, groups) is pending
        assert pending.n_features_in_ == 3  # validated and set at once
        with pytest.raises(NotFittedError, match="fit_pending"):
            _predict(pending, kind, X, groups)
    assert len(jobs) == 1
    fit_pending(jobs)
    np.testing.assert_array_equal(
        _predict(pending, kind, X, groups), _predict(direct, kind, X, groups)
    )
    assert pending.loss_curve_ == direct.loss_curve_
    assert pending.validation_loss_curve_ == direct.validation_loss_curve_
    assert pending.n_epochs_ == direct.n_epochs_
    fit_pending(jobs)  # done jobs are skipped
    assert pending.n_epochs_ == direct.n_epochs_


def test_pipelines_fit_their_other_steps_and_errors_raise_at_once(data):
    X, y, _ = data
    study = make_study_pipeline(DFNNRegressor(**FAST["dfnn"]))
    linear = make_pipeline(StandardScaler(), LinearRegression())
    with collect_fits() as jobs:
        study.fit(X, y)
        linear.fit(X, y)  # not a torch estimator: fitted at once, no job
        with pytest.raises(ValueError, match="n_layers"):
            DFNNRegressor(n_layers=0).fit(X, y)
    assert len(jobs) == 1
    assert linear.predict(X[:2]).shape == (2, 2)
    fit_pending(jobs)
    direct = make_study_pipeline(DFNNRegressor(**FAST["dfnn"])).fit(X, y)
    np.testing.assert_array_equal(study.predict(X), direct.predict(X))


def test_jobs_pickle_with_their_pipelines(data):
    X, y, _ = data
    models = [
        make_pipeline(StandardScaler(), DFNNRegressor(**FAST["dfnn"], n_layers=n))
        for n in (1, 2)
    ]
    with collect_fits() as jobs:
        for model in models:
            model.fit(X, y)
    remote_models, remote_jobs = pickle.loads(pickle.dumps((models, jobs)))
    fit_pending(remote_jobs)  # as a worker would
    back = pickle.loads(pickle.dumps(remote_models))
    fit_pending(jobs)
    for there, here in zip(back, models, strict=True):
        np.testing.assert_array_equal(there.predict(X), here.predict(X))


def test_a_failed_job_is_recorded_and_the_others_train(data):
    X, y, _ = data
    bad = DFNNRegressor(**{**FAST["dfnn"], "lr": 1e30})
    good = DFNNRegressor(**FAST["dfnn"])
    with collect_fits() as jobs:
        bad.fit(X, y * 1e30)
        good.fit(X, y)
    with pytest.raises(ValueError, match="errors="):
        fit_pending(jobs, errors="ignore")
    fit_pending(jobs, errors="record")
    assert isinstance(jobs[0].error, FloatingPointError) and jobs[1].error is None
    assert good.predict(X[:1]).shape == (1, 2)
    with pytest.raises(NotFittedError):
        bad.predict(X[:1])


@pytest.mark.parametrize("kind", ["dfnn", "lstm"])
def test_warm_start_continues_from_the_weights(kind, data):
    X, y, groups = data
    model = _fit(_new(kind), kind, X, y, groups)
    before = _predict(model, kind, X, groups)
    curve = list(model.loss_curve_)
    # A learning rate too small to move the weights: continuing keeps them.
    model.set_params(warm_start=True, lr=1e-12)
    _fit(model, kind, X, y, groups)
    np.testing.assert_allclose(_predict(model, kind, X, groups), before, atol=1e-5)
    n = FAST[kind]["max_epochs"]
    assert model.n_epochs_ == 2 * n and model.loss_curve_[:n] == curve
    # Without warm_start the same fit starts afresh, far from there.
    model.set_params(warm_start=False)
    _fit(model, kind, X, y, groups)
    assert np.abs(_predict(model, kind, X, groups) - before).max() > 1e-2
    with pytest.raises(ValueError, match="warm_start=False"):
        _fit(model.set_params(warm_start=True), kind, X[:, :2], y, groups)


@pytest.mark.parametrize("kind", ["dfnn", "lstm"])
def test_partial_fit_trains_one_epoch_per_call(kind, data):
    X, y, groups = data
    first = _fit(_new(kind), kind, X, y, groups, method="partial_fit")
    one_epoch = _fit(_new(kind, max_epochs=1), kind, X, y, groups)
    np.testing.assert_array_equal(
        _predict(first, kind, X, groups), _predict(one_epoch, kind, X, groups)
    )
    _fit(first, kind, X, y, groups, method="partial_fit")
    assert first.n_epochs_ == 2 and len(first.loss_curve_) == 2
    # The second call is one warm-started epoch from the first's weights.
    _fit(one_epoch.set_params(warm_start=True), kind, X, y, groups)
    np.testing.assert_array_equal(
        _predict(first, kind, X, groups), _predict(one_epoch, kind, X, groups)
    )
    kept = _predict(first, kind, X, groups)
    with pytest.raises(ValueError, match="expecting 3 features"):
        _fit(first, kind, X[:, :2], y, groups, method="partial_fit")
    np.testing.assert_array_equal(_predict(first, kind, X, groups), kept)
