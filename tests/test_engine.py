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
    _stacked_lstm,
    collect_fits,
    fit_pending,
    make_study_pipeline,
)
from handtool.estimators._backends import Numpy, Torch
from handtool.estimators._modules import MLP, LSTMNet, MaskedMSELoss
from handtool.estimators._stacked import _train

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


@pytest.mark.parametrize("activation", ["relu", "tanh", "sigmoid", "identity"])
def test_the_kernel_trains_as_torch_autograd_and_adam_do(activation, data):
    """Manual gradients and Adam against torch's, from the same init and order."""
    X, y, _ = data
    model = DFNNRegressor(
        **{**FAST["dfnn"], "max_epochs": 2, "lr": 1e-2}, activation=activation
    )
    with collect_fits() as jobs:
        model.fit(X, y)
    (job,) = jobs
    spec = model._net_spec(job)
    net = MLP(3, 2, 2, 8, activation)
    net.load_state_dict({k: torch.as_tensor(v) for k, v in spec.init.items()})
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    Xt, yt = torch.as_tensor(spec.X), torch.as_tensor(spec.y)
    order = np.random.default_rng(spec.order_seed)
    for _ in range(2):
        perm = torch.as_tensor(order.permutation(len(Xt)))
        for start in range(0, len(perm), 32):
            idx = perm[start : start + 32]
            opt.zero_grad()
            torch.nn.functional.mse_loss(net(Xt[idx]), yt[idx]).backward()
            opt.step()
    fit_pending(jobs)
    for key, value in net.state_dict().items():
        np.testing.assert_allclose(
            model.net_.module_.state_dict()[key].numpy(), value.numpy(), atol=1e-5
        )


def test_the_initialisation_is_torch_s_default_nn_linear_init(data):
    """A seed's initial weights are what torch's default ``nn.Linear`` draws
    (kaiming-uniform weights, uniform biases) under the fit's torch seed."""
    X, y, _ = data
    model = DFNNRegressor(**FAST["dfnn"])
    with collect_fits() as jobs:
        model.fit(X, y)
    (job,) = jobs
    init = model._net_spec(job).init
    torch.manual_seed(job.seed)
    plain = torch.nn.Sequential(
        torch.nn.Linear(3, 8),
        torch.nn.ReLU(),
        torch.nn.Linear(8, 8),
        torch.nn.ReLU(),
        torch.nn.Linear(8, 2),
    ).state_dict()
    assert sorted(init) == sorted(f"layers.{k}" for k in plain)
    for key, value in plain.items():
        np.testing.assert_array_equal(init[f"layers.{key}"], value.numpy())


def test_a_stack_ends_each_network_as_its_own_fit(data):
    """Widths, rows, seeds, learning rates, early stopping and dropout differ."""
    X, y, _ = data
    rng = np.random.default_rng(0)
    cases = []
    for i, (units, rows, lr) in enumerate(
        [(8, 120, 1e-2), (5, 97, 1e-2), (8, 64, 3e-2), (6, 120, 1e-3), (8, 33, 1e-2)]
    ):
        keep = np.sort(rng.choice(len(X), rows, replace=False))
        params = {
            **FAST["dfnn"],
            "n_units": units,
            "lr": lr,
            "random_state": i,
            "max_epochs": 12,
            "validation": 0.25,
            "early_stopping": True,
            "patience": 2,
        }
        cases.append((params, X[keep], y[keep]))
    stacked = [DFNNRegressor(**params) for params, _, _ in cases]
    with collect_fits() as jobs:
        for model, (_, Xk, yk) in zip(stacked, cases, strict=True):
            model.fit(Xk, yk)
    fit_pending(jobs)
    epochs = set()
    for model, (params, Xk, yk) in zip(stacked, cases, strict=True):
        alone = DFNNRegressor(**params).fit(Xk, yk)
        np.testing.assert_allclose(model.predict(X), alone.predict(X), atol=1e-6)
        assert model.loss_curve_ == pytest.approx(alone.loss_curve_, rel=1e-6)
        assert model.n_epochs_ == alone.n_epochs_ == len(model.net_.history)
        epochs.add(model.n_epochs_)
    assert min(epochs) < 12  # some stopped early, in a stack that went on


def test_dropout_in_a_stack_is_each_network_s_own(data):
    """Its own masks: drawn at its own width, also where its rows run out first."""
    X, y, _ = data
    params = [
        {**FAST["dfnn"], "dropout": 0.3, "random_state": s, "n_units": u}
        for s, u in ((0, 8), (1, 5))
    ]
    rows = (120, 90)
    stacked = [DFNNRegressor(**p) for p in params]
    with collect_fits() as jobs:
        for model, n in zip(stacked, rows, strict=True):
            model.fit(X[:n], y[:n])
    fit_pending(jobs)
    for model, p, n in zip(stacked, params, rows, strict=True):
        alone = DFNNRegressor(**p).fit(X[:n], y[:n])
        np.testing.assert_allclose(model.predict(X), alone.predict(X), atol=1e-6)
    assert not np.allclose(stacked[0].predict(X), stacked[1].predict(X))


def test_verbose_prints_the_epoch_table(data, capsys):
    X, y, _ = data
    DFNNRegressor(**FAST["dfnn"], validation=0.2, verbose=1).fit(X, y)
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["epoch", "train_loss", "valid_loss", "dur"]
    assert len(lines) == 2 + FAST["dfnn"]["max_epochs"]


@pytest.fixture(params=["wavefront", "by layer"])
def lstm_kernel(request, monkeypatch):
    """Both LSTM kernels: the wavefront one (narrow, deep stacks), layer by layer."""
    if request.param == "by layer":
        monkeypatch.setattr(_stacked_lstm, "WAVEFRONT_UNITS", 0)
    return request.param


@pytest.mark.parametrize("n_layers", [1, 2])
def test_the_lstm_kernel_trains_as_torch_autograd_and_adam_do(
    n_layers, lstm_kernel, data
):
    """Manual back-propagation through time against torch's nn.LSTM."""
    if n_layers == 1 and lstm_kernel == "wavefront":
        pytest.skip("one layer trains layer by layer")
    X, y, groups = data
    model = LSTMRegressor(**{**FAST["lstm"], "max_epochs": 2}, n_layers=n_layers)
    with collect_fits() as jobs:
        model.fit(X, y, groups=groups)
    (job,) = jobs
    spec = model._net_spec(job)
    net = LSTMNet(3, 2, n_layers, FAST["lstm"]["n_units"])
    net.load_state_dict({k: torch.as_tensor(v) for k, v in spec.init.items()})
    opt = torch.optim.Adam(net.parameters(), lr=FAST["lstm"]["lr"])
    loss = MaskedMSELoss()
    Xt, yt = torch.as_tensor(spec.X), torch.as_tensor(spec.y)
    order = np.random.default_rng(spec.order_seed)
    for _ in range(2):
        perm = torch.as_tensor(order.permutation(len(Xt)))
        for start in range(0, len(perm), 16):
            idx = perm[start : start + 16]
            opt.zero_grad()
            loss(net(Xt[idx]), yt[idx]).backward()
            opt.step()
    fit_pending(jobs)
    for key, value in net.state_dict().items():
        np.testing.assert_allclose(
            model.net_.module_.state_dict()[key].numpy(), value.numpy(), atol=1e-5
        )


def test_an_lstm_stack_ends_each_network_as_its_own_fit(lstm_kernel, data):
    X, y, groups = data
    cases = [
        ({"n_units": 6, "random_state": 0, "dropout": 0.2}, 120),
        ({"n_units": 4, "random_state": 1, "dropout": 0.2}, 80),
        ({"n_units": 6, "random_state": 2, "dropout": 0.2, "lr": 3e-2}, 100),
    ]
    common = {
        **FAST["lstm"],
        "n_layers": 2,
        "max_epochs": 8,
        "validation": 0.3,
        "early_stopping": True,
        "patience": 2,
    }
    stacked = [LSTMRegressor(**{**common, **p}) for p, _ in cases]
    with collect_fits() as jobs:
        for model, (_, rows) in zip(stacked, cases, strict=True):
            model.fit(X[:rows], y[:rows], groups=groups[:rows])
    fit_pending(jobs)
    for model, (p, rows) in zip(stacked, cases, strict=True):
        alone = LSTMRegressor(**{**common, **p}).fit(
            X[:rows], y[:rows], groups=groups[:rows]
        )
        np.testing.assert_allclose(
            model.predict(X, groups=groups), alone.predict(X, groups=groups), atol=1e-6
        )
        assert model.n_epochs_ == alone.n_epochs_
        assert model.validation_loss_curve_ == pytest.approx(
            alone.validation_loss_curve_, rel=1e-6
        )


def test_the_torch_backend_trains_as_the_numpy_one(lstm_kernel, data):
    """The backend a CUDA device gets, run on the CPU here (no GPU needed)."""
    X, y, groups = data
    dfnns = [
        DFNNRegressor(
            **{**FAST["dfnn"], "n_units": u, "random_state": s},
            validation=0.2,
            early_stopping=True,
            dropout=0.1,
        )
        for u, s in ((8, 0), (5, 1))
    ]
    lstms = [
        LSTMRegressor(
            **{**FAST["lstm"], "n_units": u, "random_state": s},
            n_layers=2,
            validation=0.3,
            dropout=0.2,
        )
        for u, s in ((6, 0), (4, 1))
    ]
    with collect_fits() as jobs:
        for i, model in enumerate(dfnns):
            model.fit(X[: 120 - 7 * i], y[: 120 - 7 * i])
        for model in lstms:
            model.fit(X, y, groups=groups)
    for group in (jobs[:2], jobs[2:]):
        specs = [job.estimator._net_spec(job) for job in group]
        on_numpy = _train(specs, Numpy())
        on_torch = _train(specs, Torch("cpu"))
        for a, b in zip(on_numpy, on_torch, strict=True):
            for key, value in a.weights.items():
                np.testing.assert_allclose(b.weights[key], value, atol=1e-6)
            np.testing.assert_allclose(b.train_loss, a.train_loss, rtol=1e-5)
            np.testing.assert_allclose(b.valid_loss, a.valid_loss, rtol=1e-5)


def test_stacks_train_in_worker_processes(data):
    X, y, _ = data
    models = [DFNNRegressor(**FAST["dfnn"], n_layers=n) for n in (1, 2, 3)]
    with collect_fits() as jobs:
        for model in models:
            model.fit(X, y)
    fit_pending(jobs, n_jobs=2)
    for model in models:
        alone = DFNNRegressor(**FAST["dfnn"], n_layers=model.n_layers).fit(X, y)
        np.testing.assert_array_equal(model.predict(X), alone.predict(X))


def test_a_stacked_network_ends_bitwise_where_its_own_fit_ends(data):
    """Rows whose size is no multiple of the vector width: Adam's scalar tail."""
    X, y, _ = data
    params = [{**FAST["dfnn"], "n_units": 7, "random_state": s} for s in range(4)]
    stacked = [DFNNRegressor(**p) for p in params]
    with collect_fits() as jobs:
        for model in stacked:
            model.fit(X, y)
    fit_pending(jobs)
    for model, p in zip(stacked, params, strict=True):
        alone = DFNNRegressor(**p).fit(X, y)
        np.testing.assert_array_equal(model.predict(X), alone.predict(X))


def test_lstms_of_both_kernels_never_share_a_stack(monkeypatch, data):
    """A 4-unit 2-layer LSTM trains on the wavefront alone, a 6-unit one layer
    by layer; stacked together the narrow one would be padded onto the other
    kernel, which agrees to rounding only."""
    monkeypatch.setattr(_stacked_lstm, "WAVEFRONT_UNITS", 4)
    X, y, groups = data
    params = [{**FAST["lstm"], "n_layers": 2, "n_units": u} for u in (4, 6)]
    stacked = [LSTMRegressor(**p) for p in params]
    with collect_fits() as jobs:
        for model in stacked:
            model.fit(X, y, groups=groups)
    fit_pending(jobs)
    for model, p in zip(stacked, params, strict=True):
        alone = LSTMRegressor(**p).fit(X, y, groups=groups)
        np.testing.assert_array_equal(
            model.predict(X, groups=groups), alone.predict(X, groups=groups)
        )
