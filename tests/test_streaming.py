"""make_stepper: one row at a time gives predict's numbers, for every supported stage."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from sklearn.compose import TransformedTargetRegressor
from sklearn.decomposition import PCA
from sklearn.exceptions import NotFittedError
from sklearn.feature_selection import SelectKBest, VarianceThreshold, f_regression
from sklearn.linear_model import LinearRegression, Ridge, SGDRegressor
from sklearn.multioutput import MultiOutputRegressor
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import (
    FunctionTransformer,
    MaxAbsScaler,
    MinMaxScaler,
    RobustScaler,
    StandardScaler,
)
from sklearn.svm import SVR
from sklearn.tree import DecisionTreeRegressor

from handtool.estimators import DFNNRegressor, LSTMRegressor, make_study_pipeline
from handtool.hand import default_hand_model
from handtool.streaming import Stepper, make_stepper

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(200, 6)) * [1, 2, 3, 0.5, 1, 10] + [0, 1, -2, 3, 0, 5]
    y = np.c_[X[:, 0] + X[:, 1], X[:, 2] * X[:, 3], np.tanh(X[:, 4])]
    return X, y


def _stepped(stepper, X):
    # No copy: every step returns an array of its own.
    return np.array([stepper.step(row) for row in X])


def _assert_steps_like(model, X, method="predict", atol=1e-10):
    stepper = make_stepper(model)
    expected = getattr(model, method)(X)
    got = _stepped(stepper, X)
    np.testing.assert_allclose(got, expected.reshape(len(X), -1), rtol=1e-9, atol=atol)
    return stepper


@pytest.mark.parametrize(
    "transformer",
    [
        StandardScaler(),
        StandardScaler(with_mean=False),
        StandardScaler(with_std=False),
        MinMaxScaler(),
        MinMaxScaler(feature_range=(-1, 2), clip=True),
        MaxAbsScaler(),
        RobustScaler(),
        RobustScaler(with_centering=False),
        PCA(n_components=3),
        PCA(n_components=4, whiten=True),
        VarianceThreshold(0.5),
    ],
    ids=repr,
)
def test_builtin_transformers_step_like_transform(transformer, data):
    X, _y = data
    model = transformer.fit(X[:150])
    stepper = _assert_steps_like(model, X[150:], method="transform")
    assert stepper.slow_stages == []


def test_selector_and_linear_models(data):
    X, y = data
    for model in (
        make_pipeline(SelectKBest(f_regression, k=3), LinearRegression()).fit(
            X, y[:, 0]
        ),
        make_pipeline(StandardScaler(), Ridge(alpha=0.5)).fit(X, y),
        make_pipeline(StandardScaler(), SGDRegressor(random_state=0)).fit(X, y[:, 1]),
    ):
        stepper = _assert_steps_like(model, X)
        assert stepper.slow_stages == []


def test_tree_steps_like_predict_including_ties(data):
    X, y = data
    tree = DecisionTreeRegressor(max_depth=8, random_state=0).fit(X, y)
    _assert_steps_like(tree, X)
    # Rows right on a threshold go the way sklearn sends them (float32 compare).
    t = tree.tree_
    X_edge = np.repeat(X[:1], 5, axis=0)
    for i, node in enumerate(np.flatnonzero(t.children_left != -1)[:5]):
        X_edge[i, t.feature[node]] = t.threshold[node]
    _assert_steps_like(tree, X_edge)


def test_own_estimators_step_like_predict(data):
    X, y = data
    dfnn = DFNNRegressor(n_units=8, max_epochs=3, random_state=0).fit(X, y)
    stepper = _assert_steps_like(dfnn, X, atol=1e-12)
    assert [kind for _, _, kind, _ in stepper.stages] == ["own"]
    for activation in ("tanh", "sigmoid", "identity"):
        model = DFNNRegressor(
            n_units=5, activation=activation, max_epochs=1, random_state=0
        )
        _assert_steps_like(model.fit(X, y), X[:20], atol=1e-12)


def test_lstm_stepper_equals_predict_per_session(data):
    X, y = data
    groups = np.repeat([0, 1], 100)
    model = LSTMRegressor(
        n_units=8, sequence_length=16, burn_in=4, max_epochs=3, random_state=0
    )
    model.fit(X, y, groups=groups)
    stepper = make_stepper(model)
    expected = model.predict(X, groups=groups)
    np.testing.assert_allclose(
        stepper.run(X, groups=groups), expected, rtol=1e-5, atol=1e-5
    )
    # By hand: without reset() the state of session 0 leaks into session 1.
    stepper.reset()
    _stepped(stepper, X[:100])
    leaked = _stepped(stepper, X[100:])
    assert np.abs(leaked - expected[100:]).max() > 1e-6
    stepper.reset()
    np.testing.assert_allclose(_stepped(stepper, X[100:]), expected[100:], atol=1e-5)


def test_study_pipeline_with_joint_angles_selection_pca_and_encoded_targets():
    model_hand = default_hand_model()
    rng = np.random.default_rng(1)
    lo, hi = model_hand.joint_ranges.T
    angles = lo + (hi - lo) * rng.uniform(0.2, 0.8, size=(300, model_hand.n_joints))
    quats = np.asarray(model_hand.segment_quaternions(angles)).reshape(300, -1)
    y = np.c_[
        angles[:, 0] - angles[:, 4],
        angles[:, 13],
        170 * np.sin(np.radians(angles[:, 8])),
        angles[:, 9] / 3,
    ]
    model = make_study_pipeline(
        "dfnn",
        joint_angles=True,
        select=8,
        pca=5,
        encode_angles=[2],
        n_units=8,
        max_epochs=3,
        random_state=0,
    ).fit(quats, y)
    stepper = make_stepper(model)
    names = [name for name, *_ in stepper.stages]
    assert names == [
        "regressor.joint_angles",
        "regressor.scale",
        "regressor.select",
        "regressor.pca",
        "regressor.model",
        "transformer.scale",
        "transformer.encode",
    ]
    assert stepper.slow_stages == [], stepper
    expected = model.predict(quats[:50])
    np.testing.assert_allclose(
        _stepped(stepper, quats[:50]), expected, rtol=1e-5, atol=1e-5
    )


def test_fallback_is_correct_and_says_it_is_slower(data):
    X, y = data
    model = TransformedTargetRegressor(
        regressor=make_pipeline(StandardScaler(), MultiOutputRegressor(SVR())),
        func=np.arcsinh,
        inverse_func=np.sinh,
        check_inverse=False,
    ).fit(X, y)
    stepper = _assert_steps_like(model, X[:20], atol=1e-9)
    assert set(stepper.slow_stages) == {"regressor.multioutputregressor", "transformer"}
    assert "slower: regressor.multioutputregressor, transformer" in repr(stepper)
    with pytest.raises(TypeError, match="no allocation-free stepper"):
        make_stepper(model, allow_fallback=False)


def test_target_transformer_identity_and_scaler(data):
    X, y = data
    for transformer in (None, StandardScaler(), MinMaxScaler()):
        model = TransformedTargetRegressor(regressor=Ridge(), transformer=transformer)
        stepper = _assert_steps_like(model.fit(X, y), X)
        assert stepper.slow_stages == []
    plain = TransformedTargetRegressor(regressor=Ridge()).fit(X, y[:, 0])
    assert make_stepper(plain).step(X[0]).shape == (1,)


@pytest.mark.parametrize("final", ["ridge", "dfnn", "lstm"])
def test_a_list_of_steps_equals_predict(data, final):
    X, y = data
    last = {
        "ridge": Ridge(),
        "dfnn": DFNNRegressor(n_units=8, max_epochs=2, random_state=0),
        "lstm": LSTMRegressor(
            n_units=8, sequence_length=16, burn_in=4, max_epochs=2, random_state=0
        ),
    }[final]
    model = make_pipeline(StandardScaler(), PCA(3), last).fit(X, y)
    stepper = make_stepper(model)
    steps = [stepper.step(row) for row in X[:40]]
    np.testing.assert_allclose(np.array(steps), model.predict(X[:40]), atol=1e-5)
    assert len({id(a) for a in steps}) == len(steps)


def test_step_writes_into_out_when_given(data):
    X, y = data
    stepper = make_stepper(make_pipeline(StandardScaler(), PCA(3), Ridge()).fit(X, y))
    first = stepper.step(X[0])
    kept = first.copy()
    buf = np.empty(3)
    assert stepper.step(X[1], out=buf) is buf
    np.testing.assert_array_equal(first, kept)  # the step after left it alone
    np.testing.assert_allclose(buf, stepper.step(X[1]))
    with pytest.raises(ValueError, match="broadcast"):
        stepper.step(X[1], out=np.empty(2))


def test_step_input_is_checked(data):
    X, y = data
    stepper = make_stepper(make_pipeline(StandardScaler(), Ridge()).fit(X, y))
    assert stepper.n_features_in_ == 6 and stepper.n_outputs_ == 3
    with pytest.raises(
        ValueError,
        match=r"n_features_in_=6 values \(a 1-D array\), got an array of shape \(5,\)",
    ):
        stepper.step(X[0, :5])
    with pytest.raises(ValueError, match=r"shape \(1, 6\)"):
        stepper.step(X[:1])
    bad = X[0].copy()
    bad[2] = np.nan
    with pytest.raises(ValueError, match="NaN or infinity"):
        stepper.step(bad)
    bad[2] = -np.inf
    with pytest.raises(ValueError, match="NaN or infinity"):
        stepper.step(bad)
    expected = stepper.step(X[0]).copy()
    np.testing.assert_allclose(stepper.step(X[0].tolist()), expected)
    np.testing.assert_allclose(
        stepper.step(X[0].astype(np.float32)), expected, rtol=1e-6
    )
    unchecked = make_stepper(
        make_pipeline(StandardScaler(), Ridge()).fit(X, y), check_input=False
    )
    np.testing.assert_allclose(unchecked.step(X[0]), expected)


def test_unfitted_models_are_refused():
    with pytest.raises(NotFittedError):
        make_stepper(make_pipeline(StandardScaler(), Ridge()))
    with pytest.raises(NotFittedError):
        make_stepper(DFNNRegressor())


def test_run_matches_predict_and_returns_copies(data):
    X, y = data
    model = make_pipeline(StandardScaler(), Ridge()).fit(X, y)
    stepper = make_stepper(model)
    assert isinstance(stepper, Stepper)
    out = stepper.run(X)
    np.testing.assert_allclose(out, model.predict(X), rtol=1e-10)
    assert stepper.run(X[:0]).shape == (0, 3)


def test_passthrough_steps_are_skipped(data):
    X, y = data
    model = make_pipeline(
        StandardScaler(), "passthrough", FunctionTransformer(), Ridge()
    ).fit(X, y)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing warns per row
        stepper = _assert_steps_like(model, X[:10])
    assert stepper.slow_stages == ["functiontransformer"]


@given(
    n_rows=st.integers(10, 40),
    n_cols=st.integers(1, 6),
    scale=st.floats(1e-3, 1e3),
    seed=st.integers(0, 2**16),
)
def test_property_scaler_pca_ridge_steps_like_predict(n_rows, n_cols, scale, seed):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n_rows, n_cols)) * scale
    y = X @ rng.normal(size=(n_cols, 2)) + rng.normal(size=(n_rows, 2))
    model = make_pipeline(
        StandardScaler(), PCA(n_components=min(n_cols, 3)), MinMaxScaler(), Ridge()
    ).fit(X, y)
    stepper = make_stepper(model)
    np.testing.assert_allclose(
        _stepped(stepper, X),
        model.predict(X),
        rtol=1e-7,
        atol=1e-7 * (1 + np.abs(y).max()),
    )


# -- searches, wrapped sequence models, the glove stepper -----------------------------

FAST_LSTM = {
    "n_units": 6,
    "sequence_length": 12,
    "burn_in": 3,
    "max_epochs": 2,
    "random_state": 0,
}


def test_a_fitted_search_steps_as_its_best_estimator(data):
    from sklearn.model_selection import GridSearchCV

    X, y = data
    groups = np.repeat([0, 1], 100)
    search = GridSearchCV(LSTMRegressor(**FAST_LSTM), {"n_units": [4, 6]}, cv=2).fit(
        X, y
    )
    stepper = make_stepper(search)
    # One stateful stepper, not search.predict on one row per step.
    assert [(n, k) for n, _, k, _ in stepper.stages] == [("lstmregressor", "own")]
    assert stepper.stages[0][1] is search.best_estimator_
    np.testing.assert_allclose(
        stepper.run(X, groups=groups),
        search.best_estimator_.predict(X, groups=groups),
        rtol=1e-5,
        atol=1e-5,
    )
    study = GridSearchCV(
        make_study_pipeline("dfnn", max_epochs=1, random_state=0),
        {"regressor__model__n_units": [3]},
        cv=2,
    ).fit(X, y)
    stepper = _assert_steps_like(study, X[:20], atol=1e-9)
    assert stepper.slow_stages == []
    no_refit = GridSearchCV(Ridge(), {"alpha": [1.0]}, cv=2, refit=False).fit(X, y)
    with pytest.raises(ValueError, match="refit=False, so it has no model to step"):
        make_stepper(no_refit)


class _SessionModel(Ridge):
    """A third-party sequence model: it takes session ids at predict."""

    def predict(self, X, groups=None):
        return super().predict(X)


def test_a_fallback_around_a_sequence_model_is_refused(data):
    from sklearn.ensemble import VotingRegressor

    X, y = data
    lstm = VotingRegressor(
        [("lstm", LSTMRegressor(**FAST_LSTM)), ("ridge", Ridge())]
    ).fit(X, y[:, 0])
    with pytest.raises(TypeError, match=r"'votingregressor': VotingRegressor wraps a"):
        make_stepper(lstm)
    other = VotingRegressor([("seq", _SessionModel()), ("ridge", Ridge())])
    with pytest.raises(TypeError, match="restart the sequence's state at every step"):
        make_stepper(make_pipeline(StandardScaler(), other).fit(X, y[:, 0]))
    # Without a sequence model inside, the fallback still serves, named.
    plain = VotingRegressor([("a", Ridge()), ("b", Ridge(alpha=3.0))]).fit(X, y[:, 0])
    stepper = _assert_steps_like(plain, X[:10])
    assert stepper.slow_stages == ["votingregressor"]
    assert "  votingregressor: VotingRegressor [fallback]" in repr(stepper)


def test_top_level_stages_are_named_after_their_class(data):
    X, y = data
    assert "  svr: SVR [fallback]" in repr(make_stepper(SVR().fit(X, y[:, 0])))
    multi = make_stepper(MultiOutputRegressor(Ridge()).fit(X, y))
    assert [name for name, *_ in multi.stages] == ["multioutputregressor"]


def test_glove_stepper_puts_the_sessions_static_pose_in_front():
    from handtool.datasets import make_hand_tool_dataset
    from handtool.preprocessing import JointAngles
    from handtool.streaming import make_glove_stepper

    raw = make_hand_tool_dataset(
        n_sessions=1,
        duration_s=2.0,
        random_state=3,
        representation="quaternions",
        calibrated=False,
    )
    pose = raw.meta["static_pose"][0]
    angles = JointAngles(static_pose=pose).fit_transform(raw.X)
    model = make_pipeline(StandardScaler(), Ridge()).fit(angles, raw.y)
    stepper = make_glove_stepper(model, static_pose=pose)
    assert stepper.n_features_in_ == 48 and stepper.slow_stages == []
    np.testing.assert_allclose(
        _stepped(stepper, raw.X[:30]), model.predict(angles[:30]), atol=1e-8
    )
    # Without the pose the mounting offsets stay in the joint angles.
    uncalibrated = _stepped(make_glove_stepper(model), raw.X[:30])
    assert np.abs(uncalibrated - model.predict(angles[:30])).max() > 1.0
    # A model of the quaternions is stepped as it is, and keeps its own pose.
    own = make_pipeline(JointAngles(static_pose=pose), Ridge()).fit(raw.X, raw.y)
    np.testing.assert_allclose(
        _stepped(make_glove_stepper(own), raw.X[:5]), own.predict(raw.X[:5]), atol=1e-8
    )
    with pytest.raises(
        ValueError, match="its\\s+own JointAngles holds the calibration"
    ):
        make_glove_stepper(own, static_pose=pose)
    with pytest.raises(ValueError, match="takes 6 columns"):
        make_glove_stepper(make_pipeline(Ridge()).fit(raw.X[:, :6], raw.y))
