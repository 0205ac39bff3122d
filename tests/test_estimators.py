"""DFNNRegressor, LSTMRegressor and the study pipeline: behaviour and bad input."""

from __future__ import annotations

import pickle

import joblib
import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from sklearn.exceptions import NotFittedError
from sklearn.utils.validation import check_is_fitted

from handtool.estimators import (
    DFNNRegressor,
    LSTMRegressor,
    make_baseline,
    make_study_pipeline,
)
from handtool.estimators._sequences import session_indices, training_windows

torch.set_num_threads(1)

FAST_DFNN = {"n_units": 8, "max_epochs": 5, "lr": 1e-2, "random_state": 0}
FAST_LSTM = {
    "n_units": 8,
    "sequence_length": 10,
    "burn_in": 3,
    "max_epochs": 5,
    "lr": 1e-2,
    "random_state": 0,
}


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(240, 4))
    y = np.c_[X[:, 0] - X[:, 1], np.tanh(X[:, 2]), X[:, 3] ** 2]
    groups = np.repeat([10, 11, 12], 80)
    return X, y, groups


@pytest.fixture(scope="module", params=["dfnn", "lstm"])
def fitted(request, data):
    X, y, groups = data
    if request.param == "dfnn":
        return DFNNRegressor(**FAST_DFNN).fit(X, y)
    return LSTMRegressor(**FAST_LSTM).fit(X, y, groups=groups)


def _new(kind, **kw):
    return (
        DFNNRegressor(**{**FAST_DFNN, **kw})
        if kind == "dfnn"
        else LSTMRegressor(**{**FAST_LSTM, **kw})
    )


def _fit(model, X, y, groups):
    return (
        model.fit(X, y, groups=groups)
        if isinstance(model, LSTMRegressor)
        else model.fit(X, y)
    )


# -- determinism, dtypes, shapes ---------------------------------------------------


@pytest.mark.parametrize("kind", ["dfnn", "lstm"])
def test_same_random_state_same_predictions(kind, data):
    X, y, groups = data
    a = _fit(_new(kind), X, y, groups).predict(X)
    b = _fit(_new(kind), X, y, groups).predict(X)
    c = _fit(_new(kind, random_state=1), X, y, groups).predict(X)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1e-4


@pytest.mark.parametrize("kind", ["dfnn", "lstm"])
def test_fit_leaves_global_torch_state_alone(kind, data):
    X, y, groups = data
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    torch.set_num_threads(2)
    try:
        _fit(_new(kind, max_epochs=1), X, y, groups)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(1)
    torch.testing.assert_close(torch.rand(3), expected)


def test_one_torch_thread_blocks_in_threads_restore_in_any_order():
    import threading

    from handtool.estimators._torch import one_torch_thread

    log = {}
    a_in, b_in, a_out = threading.Event(), threading.Event(), threading.Event()

    def first():
        with one_torch_thread():
            log["first inside"] = torch.get_num_threads()
            a_in.set()
            b_in.wait(10)
        log["first after"] = torch.get_num_threads()
        a_out.set()

    def second():  # a thread started while the first is inside its block
        a_in.wait(10)
        with one_torch_thread():
            b_in.set()
            a_out.wait(10)  # the first block ends while this one runs
            log["second inside"] = torch.get_num_threads()
            with one_torch_thread():  # nested: a no-op
                log["nested"] = torch.get_num_threads()
            log["second still inside"] = torch.get_num_threads()
        log["second after"] = torch.get_num_threads()

    torch.set_num_threads(2)
    try:
        threads = [threading.Thread(target=f) for f in (first, second)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(20)
        main_after = torch.get_num_threads()
    finally:
        torch.set_num_threads(1)
    assert log == {
        "first inside": 1,
        "first after": 2,
        "second inside": 1,
        "nested": 1,
        "second still inside": 1,
        # torch seeded the second thread with the first block's 1: it restores
        # the setting from before any block, not that seed
        "second after": 2,
    }
    assert main_after == 2


def test_predictions_are_float64_and_follow_y_shape(fitted, data):
    X, y, _ = data
    pred = fitted.predict(X)
    assert pred.dtype == np.float64
    assert pred.shape == y.shape
    assert fitted.n_outputs_ == 3 and fitted.n_features_in_ == 4
    model = DFNNRegressor(**FAST_DFNN).fit(X, y[:, 0])
    assert model.predict(X).shape == (len(X),)


def test_learning_curves_are_recorded(fitted):
    assert fitted.n_epochs_ == 5
    assert len(fitted.loss_curve_) == 5
    assert fitted.loss_curve_[-1] < fitted.loss_curve_[0]
    assert fitted.validation_loss_curve_ is None


def test_the_dfnn_learns(data):
    X, y, _ = data
    model = DFNNRegressor(n_units=16, max_epochs=40, lr=1e-2, random_state=0).fit(X, y)
    assert model.score(X, y) > 0.9


def _validation_loss(model, X, y, groups, module):
    """The validation loss of a module, recomputed on the model's validation split."""
    from handtool.estimators._modules import MaskedMSELoss

    dtype = next(module.parameters()).dtype
    X32, y32 = X.astype(np.float32), y.astype(np.float32)
    seed = model._seed()  # an int random_state: the seed the fit drew
    if isinstance(model, LSTMRegressor):
        sessions = session_indices(groups, len(X), owner="test")
        X32, y32 = training_windows(
            X32, y32, sessions, model.sequence_length, model.burn_in
        )
        loss = MaskedMSELoss()
    else:
        loss = torch.nn.MSELoss()
    _, valid = model._split(len(X32), seed)
    with torch.no_grad():
        pred = module.eval()(torch.as_tensor(X32[valid], dtype=dtype))
        return float(loss(pred, torch.as_tensor(y32[valid], dtype=dtype)))


@pytest.mark.parametrize("kind", ["dfnn", "lstm"])
def test_early_stopping_stops_and_restores_the_best(kind, data):
    X, y, groups = data
    patience = 3
    model = _new(
        kind,
        max_epochs=300,
        lr=5e-2,
        validation=0.25,
        early_stopping=True,
        patience=patience,
    )
    _fit(model, X, y, groups)
    curve = model.validation_loss_curve_
    assert model.n_epochs_ < 300
    assert len(curve) == model.n_epochs_
    # It stopped `patience` epochs after the best one...
    assert model.n_epochs_ - 1 - int(np.argmin(curve)) == patience
    # ...and the weights it kept are the best epoch's, not the last one's.
    assert min(curve) < curve[-1]
    trained = model.net_.module_
    assert _validation_loss(model, X, y, groups, trained) == pytest.approx(
        min(curve), rel=1e-5
    )
    # predict runs a float64 copy of those weights
    used = model._predict_module_
    assert _validation_loss(model, X, y, groups, used) == pytest.approx(
        min(curve), rel=1e-4
    )


def test_dataframes_give_feature_names_not_forward_kwargs(data):
    pd = pytest.importorskip("pandas")
    X, y, groups = data
    frame = pd.DataFrame(X, columns=["ff_j1", "ff_j2", "ff_j3", "wr_j1"])
    for model in (DFNNRegressor(**FAST_DFNN), LSTMRegressor(**FAST_LSTM)):
        _fit(model, frame, pd.DataFrame(y), groups)
        assert list(model.feature_names_in_) == list(frame.columns)
        np.testing.assert_allclose(
            model.predict(frame), _fit(_new_like(model), X, y, groups).predict(X)
        )
        with pytest.raises(ValueError, match="feature names"):
            model.predict(frame.rename(columns={"wr_j1": "wr_j2"}))


def _new_like(model):
    return type(model)(**model.get_params())


# -- the LSTM: causality, sessions, routing ------------------------------------------


def test_lstm_is_causal(data):
    X, y, groups = data
    model = LSTMRegressor(**FAST_LSTM).fit(X, y, groups=groups)
    before = model.predict(X)
    changed = X.copy()
    changed[150:] += 5.0
    after = model.predict(changed)
    np.testing.assert_array_equal(before[:150], after[:150])
    assert np.abs(before[150:] - after[150:]).max() > 1e-3


def test_lstm_sessions_restart_the_state(data):
    X, y, groups = data
    model = LSTMRegressor(**FAST_LSTM).fit(X, y, groups=groups)
    together = model.predict(X, groups=groups)
    for g in np.unique(groups):
        alone = model.predict(X[groups == g])
        np.testing.assert_allclose(together[groups == g], alone, rtol=0, atol=1e-12)
    # Without groups the state runs on across the session boundary.
    assert np.abs(model.predict(X)[80:90] - together[80:90]).max() > 1e-6
    assert model.n_sessions_ == 3


def test_lstm_interleaved_session_ids_are_gathered_in_order(data):
    X, y, groups = data
    model = LSTMRegressor(**FAST_LSTM).fit(X, y, groups=groups)
    order = np.argsort(np.tile(np.arange(80), 3), kind="stable")  # interleave sessions
    pred = model.predict(X[order], groups=groups[order])
    np.testing.assert_allclose(pred, model.predict(X, groups=groups)[order], atol=1e-12)


def test_lstm_uses_the_past():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(600, 1))
    y = np.r_[0.0, X[:-1, 0]]  # the previous row's input: invisible to a row-wise model
    kw = {"n_units": 16, "max_epochs": 30, "lr": 1e-2, "random_state": 0}
    lstm = LSTMRegressor(sequence_length=20, burn_in=5, **kw).fit(X, y)
    dfnn = DFNNRegressor(**kw).fit(X, y)
    assert lstm.score(X, y) > 0.8
    assert dfnn.score(X, y) < 0.2


class RecordingLSTM(LSTMRegressor):
    """An LSTM that notes the session ids each predict call gets (module level: clonable)."""

    seen: list = []  # shared by every clone

    def predict(self, X, groups=None):
        RecordingLSTM.seen.append(
            None if groups is None else sorted(set(np.asarray(groups).tolist()))
        )
        return super().predict(X, groups=groups)


def _four_sessions(data):
    X, y, groups = data
    return (
        np.r_[X, X[:80]],
        np.r_[y, y[:80]],
        np.r_[groups, np.full(80, 13)],
    )


def _test_folds(X, y, groups, cv):
    return [sorted(set(groups[test].tolist())) for _, test in cv.split(X, y, groups)]


def test_groups_reach_the_lstm_through_routing_and_group_kfold(data):
    import sklearn
    from sklearn.model_selection import GridSearchCV, GroupKFold

    X, y, groups = _four_sessions(data)
    cv = GroupKFold(n_splits=2)
    RecordingLSTM.seen.clear()
    with sklearn.config_context(enable_metadata_routing=True):
        lstm = RecordingLSTM(**{**FAST_LSTM, "max_epochs": 1})
        lstm.set_fit_request(groups=True).set_score_request(groups=True)
        search = GridSearchCV(lstm, {"n_units": [4]}, cv=cv)
        search.fit(X, y, groups=groups)
    # The default scoring (LSTMRegressor.score) predicted each test fold with
    # its own sessions' ids, and the refit saw every session.
    assert RecordingLSTM.seen == _test_folds(X, y, groups, cv)
    assert search.best_estimator_.n_sessions_ == 4


def test_default_scoring_of_the_study_pipeline_predicts_session_by_session(data):
    import sklearn
    from sklearn.model_selection import GridSearchCV, GroupKFold

    X, y, groups = _four_sessions(data)
    cv = GroupKFold(n_splits=2)
    RecordingLSTM.seen.clear()
    with sklearn.config_context(enable_metadata_routing=True):
        model = make_study_pipeline(RecordingLSTM(**{**FAST_LSTM, "max_epochs": 1}))
        search = GridSearchCV(model, {"regressor__model__n_units": [4]}, cv=cv)
        search.fit(X, y, groups=groups)
    # TransformedTargetRegressor.score would call predict(X) without the ids.
    assert RecordingLSTM.seen == _test_folds(X, y, groups, cv)
    fitted = search.best_estimator_
    assert fitted.regressor_.named_steps["model"].n_sessions_ == 4
    # score(X, y, groups=g) is the r2 of predict(X, groups=g), with or without routing
    from sklearn.metrics import r2_score

    expected = r2_score(y, fitted.predict(X, groups=groups))
    assert fitted.score(X, y, groups=groups) == pytest.approx(expected)
    assert fitted.score(X, y) != pytest.approx(expected, abs=1e-9)


def test_study_pipeline_passes_groups_with_and_without_routing(data):
    import sklearn

    X, y, groups = data
    model = make_study_pipeline("lstm", **{**FAST_LSTM, "max_epochs": 1})
    model.fit(X, y, model__groups=groups)
    assert model.regressor_.named_steps["model"].n_sessions_ == 3
    expected = model.predict(X, groups=groups)
    with sklearn.config_context(enable_metadata_routing=True):
        routed = make_study_pipeline("lstm", **{**FAST_LSTM, "max_epochs": 1})
        routed.fit(X, y, groups=groups)
        assert routed.regressor_.named_steps["model"].n_sessions_ == 3
        np.testing.assert_allclose(
            routed.predict(X, groups=groups), expected, atol=1e-12
        )
        # The selector asks for the session ids too (whole sessions held out).
        selected = make_study_pipeline(
            "dfnn", select=2, **{**FAST_DFNN, "max_epochs": 1}
        )
        selected.fit(X, y, groups=groups)
        assert selected.regressor_.named_steps["select"].get_support().sum() == 2


@given(
    lengths=st.lists(st.integers(5, 60), min_size=1, max_size=4),
    length=st.integers(1, 5),
    burn_in=st.integers(0, 4),
    interleave=st.booleans(),
)
def test_training_windows_score_every_row_once(lengths, length, burn_in, interleave):
    burn_in = min(burn_in, length - 1)
    groups = np.repeat(np.arange(len(lengths)), lengths)
    if interleave:  # session ids need not be contiguous, only time-ordered
        groups = groups[np.argsort(np.arange(len(groups)) % 3, kind="stable")]
    n = len(groups)
    sessions = session_indices(groups, n, owner="test")
    assert sorted(np.concatenate(sessions).tolist()) == list(range(n))
    for rows in sessions:
        assert np.all(np.diff(rows) > 0) and len(set(groups[rows])) == 1
    X = np.arange(n, dtype=float)[:, None]
    Xw, yw = training_windows(X, X.copy(), sessions, length, burn_in)
    assert Xw.shape == (len(Xw), length, 1)
    scored = yw[~np.isnan(yw)]
    assert sorted(scored.tolist()) == list(range(n))  # every row once, no other
    for window in Xw[:, :, 0].astype(int):
        assert len(set(groups[window])) == 1  # never across a session boundary
        assert np.all(np.diff(window) > 0)  # in time order


def test_lstm_pipeline_with_encoded_targets_steps_like_predict(data):
    from handtool.streaming import make_stepper

    X, y, groups = data
    y = np.c_[y[:, :2] * 30, 170 * np.tanh(y[:, 2])]
    model = make_study_pipeline("lstm", encode_angles=[2], **FAST_LSTM)
    model.fit(X, y, model__groups=groups)
    stepper = make_stepper(model)
    assert stepper.slow_stages == []
    np.testing.assert_allclose(
        stepper.run(X, groups=groups),
        model.predict(X, groups=groups),
        rtol=1e-5,
        atol=1e-5,
    )


# -- bad input -------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["dfnn", "lstm"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_input_is_refused(kind, bad, data):
    X, y, groups = data
    Xb = X.copy()
    Xb[5, 1] = bad
    with pytest.raises(ValueError, match="NaN|infinity"):
        _fit(_new(kind), Xb, y, groups)
    yb = y.copy()
    yb[3, 0] = bad
    with pytest.raises(ValueError, match="NaN|infinity"):
        _fit(_new(kind), X, yb, groups)


def test_bad_input_at_predict(fitted, data):
    X, _, _ = data
    with pytest.raises(ValueError, match="4 features"):
        fitted.predict(X[:, :3])
    with pytest.raises(ValueError, match="2D array"):
        fitted.predict(X[0])
    Xb = X.copy()
    Xb[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        fitted.predict(Xb)


def test_lstm_trains_on_sessions_shorter_than_a_sequence(data):
    X, y, groups = data
    # Every session shorter than one window: one window per session.
    long = LSTMRegressor(**{**FAST_LSTM, "sequence_length": 1000})
    assert long.fit(X, y, groups=groups).predict(X, groups=groups).shape == y.shape
    # One short session among long ones: one shorter window, every row scored once.
    short = groups.copy()
    short[:5] = 99
    sessions = session_indices(short, len(X), owner="test")
    Xw, yw = training_windows(X, y.astype(np.float64), sessions, 10, 2)
    assert Xw.shape[1] == 10
    first = yw[0]  # session 99 comes first
    assert np.isfinite(first[:5]).all() and np.isnan(first[5:]).all()
    np.testing.assert_array_equal(Xw[0, :5], X[:5])
    assert np.isfinite(yw).all(axis=-1).sum() == len(X)
    LSTMRegressor(**FAST_LSTM).fit(X, y, groups=short)


def test_lstm_defaults_fit_a_few_rows():
    rng = np.random.default_rng(0)
    X, y = rng.normal(size=(12, 3)), rng.normal(size=12)
    model = LSTMRegressor(max_epochs=2).fit(X, y)
    assert model.predict(X).shape == (12,)


def test_lstm_sequence_errors(data):
    X, y, groups = data
    with pytest.raises(
        ValueError, match="burn_in=10 must be less than sequence_length=10"
    ):
        LSTMRegressor(**{**FAST_LSTM, "burn_in": 10}).fit(X, y)
    with pytest.raises(
        ValueError, match=r"groups has shape \(239,\) but X has 240 rows"
    ):
        LSTMRegressor(**FAST_LSTM).fit(X, y, groups=groups[:-1])
    model = LSTMRegressor(**FAST_LSTM).fit(X, y)
    with pytest.raises(ValueError, match="groups has shape"):
        model.predict(X, groups=groups[:10])


@pytest.mark.parametrize(
    ("params", "match"),
    [
        ({"n_layers": 0}, "'n_layers' parameter"),
        ({"n_units": 2.5}, "'n_units' parameter"),
        ({"activation": "gelu"}, "'activation' parameter"),
        ({"validation": 1.5}, "'validation' parameter"),
        ({"early_stopping": True}, "early_stopping=True needs a validation set"),
        (
            {"device": "cuda:7"}
            if not torch.cuda.is_available()
            else {"device": "tpu"},
            "device=",
        ),
        ({"validation": 0.001}, "leaves 0 for validation"),
    ],
)
def test_bad_parameters_name_themselves(params, match, data):
    X, y, _ = data
    with pytest.raises(ValueError, match=match):
        DFNNRegressor(**{**FAST_DFNN, **params}).fit(X, y)


def test_a_failed_fit_leaves_nothing_fitted(data):
    X, y, _ = data
    model = DFNNRegressor(**FAST_DFNN).fit(X, y)
    check_is_fitted(model)
    with pytest.raises(ValueError, match="NaN"):
        model.fit(np.full_like(X, np.nan), y)
    with pytest.raises(NotFittedError):
        model.predict(X)
    assert not [k for k in vars(model) if k.endswith("_")]


def test_divergence_is_an_error_and_leaves_nothing_fitted(data):
    X, y, groups = data
    for model in (DFNNRegressor(**FAST_DFNN), LSTMRegressor(**FAST_LSTM)):
        with pytest.raises(
            FloatingPointError,
            match=r"training diverged: the training loss is inf.*Lower lr",
        ):
            _fit(model, X, y * 1e20, groups)
        assert not [k for k in vars(model) if k.endswith("_")]


# -- persistence, ONNX ---------------------------------------------------------------


def test_fitted_pipeline_survives_pickle_and_joblib(tmp_path, data):
    X, y, _ = data
    model = make_study_pipeline("dfnn", **FAST_DFNN).fit(X, y)
    expected = model.predict(X)
    np.testing.assert_array_equal(
        pickle.loads(pickle.dumps(model)).predict(X), expected
    )
    joblib.dump(model, tmp_path / "model.joblib")
    np.testing.assert_array_equal(
        joblib.load(tmp_path / "model.joblib").predict(X), expected
    )


def test_weights_only_save_and_load(tmp_path, fitted, data):
    from handtool.estimators import load_weights, save_weights

    X, _, _groups = data
    path = tmp_path / "model.pt"
    save_weights(fitted, path)
    blob = torch.load(path, weights_only=True, map_location="cpu")  # no pickled code
    assert set(blob) == {"format", "class", "params", "fitted", "state_dict"}
    loaded = load_weights(path)
    assert type(loaded) is type(fitted)
    assert loaded.get_params() == fitted.get_params()
    np.testing.assert_array_equal(loaded.predict(X), fitted.predict(X))
    assert loaded.loss_curve_ == fitted.loss_curve_


def test_weights_file_errors(tmp_path, data):
    from handtool.estimators import load_weights, save_weights

    X, y, _ = data
    torch.save({"something": torch.zeros(1)}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a handtool weights file"):
        load_weights(tmp_path / "other.pt")
    (tmp_path / "text.pt").write_text("not torch at all\n")
    (tmp_path / "empty.pt").write_bytes(b"")
    np.savez(tmp_path / "arrays.npz", x=np.zeros(3))
    pickle.dump({"a": 1}, open(tmp_path / "plain.pkl", "wb"))  # noqa: SIM115
    for name in ("text.pt", "empty.pt", "arrays.npz", "plain.pkl"):
        with pytest.raises(ValueError, match="not a handtool weights file"):
            load_weights(tmp_path / name)
    with pytest.raises(FileNotFoundError):
        load_weights(tmp_path / "missing.pt")
    with pytest.raises(NotFittedError):
        save_weights(DFNNRegressor(), tmp_path / "x.pt")
    with pytest.raises(TypeError, match="handtool.save_model"):
        save_weights(
            make_study_pipeline("dfnn", **FAST_DFNN).fit(X, y), tmp_path / "x.pt"
        )


def test_weights_keep_a_numpy_integer_seed(tmp_path, data):
    from handtool.estimators import load_weights, save_weights

    X, y, _ = data
    model = DFNNRegressor(**{**FAST_DFNN, "random_state": np.int64(7)}).fit(X, y)
    save_weights(model, tmp_path / "m.pt")
    loaded = load_weights(tmp_path / "m.pt")
    assert loaded.random_state == 7 and type(loaded.random_state) is int
    refit = load_weights(tmp_path / "m.pt").fit(X, y)  # the same seed: the same fit
    np.testing.assert_array_equal(refit.predict(X), model.predict(X))


def test_onnx_export_matches_torch(tmp_path, fitted, data):
    pytest.importorskip("onnxscript")
    ort = pytest.importorskip("onnxruntime")
    from handtool.estimators import export_onnx

    X, _, _ = data
    path = export_onnx(fitted, tmp_path / "model.onnx")
    session = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    x32 = X[:40].astype(np.float32)
    if isinstance(fitted, DFNNRegressor):
        (got,) = session.run(None, {"X": x32})
    else:  # step through the first session, feeding the state back
        n_layers, n_units = fitted.n_layers, fitted.n_units
        h = np.zeros((n_layers, 1, n_units), np.float32)
        c = np.zeros_like(h)
        rows = []
        for row in x32:
            y, h, c = session.run(None, {"x": row[None], "h": h, "c": c})
            rows.append(y[0])
        got = np.array(rows)
    np.testing.assert_allclose(got, fitted.predict(X[:40]), atol=1e-4)


# -- the study pipeline and baselines ----------------------------------------------


@pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")
@pytest.mark.parametrize("name", ["tree", "svr", "linear", "mlp"])
def test_baselines_share_the_target_handling(name, data):
    X, y, _ = data
    params = {"max_iter": 20} if name == "mlp" else {}
    model = make_study_pipeline(name, random_state=0, **params).fit(X * 10, y * 30)
    assert model.predict(X * 10).shape == y.shape
    assert model.score(X * 10, y * 30) > 0.3


def test_unknown_constructor_parameters_list_the_valid_ones():
    with pytest.raises(
        ValueError, match=r"\['bogus'\] is not a parameter of DFNNRegressor"
    ):
        make_study_pipeline("dfnn", bogus=1)
    with pytest.raises(ValueError, match=r"of SVR \(estimator 'svr'\).*'epsilon'"):
        make_baseline("svr", n_layers=2)
    with pytest.raises(
        ValueError, match=r"are not parameters of LSTMRegressor.*'n_units'"
    ):
        make_baseline("lstm", units=2, layers=1)
    assert make_baseline("svr", C=3.0).estimator.C == 3.0


def test_make_baseline_names():
    assert type(make_baseline("tree")).__name__ == "DecisionTreeRegressor"
    assert type(make_baseline("svr")).__name__ == "MultiOutputRegressor"
    assert make_baseline("mlp").hidden_layer_sizes == (20, 20)
    with pytest.raises(ValueError, match="name='forest' is not a known estimator"):
        make_baseline("forest")
    with pytest.raises(TypeError, match="set them on the estimator instance"):
        make_study_pipeline(DFNNRegressor(), n_units=3)


def test_param_grid_names_are_stable():
    model = make_study_pipeline("dfnn", pca=3)
    params = model.get_params()
    assert (
        "regressor__model__n_layers" in params and "regressor__model__n_units" in params
    )
    assert [n for n, _ in model.regressor.steps] == ["scale", "pca", "model"]


def test_angle_encoding_predicts_across_the_wrap():
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, size=(400, 2))
    yaw = np.degrees(np.arctan2(X[:, 0], X[:, 1]))  # jumps from 180 to -180 at X1 < 0
    y = np.c_[yaw, 10 * X[:, 0]]
    encoded = make_study_pipeline(
        "dfnn", encode_angles=[0], n_units=32, max_epochs=40, lr=1e-2, random_state=0
    ).fit(X, y)
    pred = encoded.predict(X)
    assert pred.min() >= -180.0 and pred.max() < 180.0
    from handtool.metrics import rmse_per_output

    plain = make_study_pipeline(
        "dfnn", n_units=32, max_epochs=40, lr=1e-2, random_state=0
    )
    plain.fit(X, y)
    assert rmse_per_output(y, pred)[0] < 0.5 * rmse_per_output(y, plain.predict(X))[0]
