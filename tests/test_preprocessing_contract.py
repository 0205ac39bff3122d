"""sklearn's transformer invariants for the quaternion transformers, on valid data.

sklearn's own checks feed random columns, which are not unit quaternions of
the width these transformers take (see EXPECTED_FAILURES in test_common.py);
this module asserts the same properties on data they accept.
"""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from sklearn.base import clone
from sklearn.exceptions import NotFittedError
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.utils._testing import create_memmap_backed_data

from handtool.hand import default_hand_model
from handtool.preprocessing import JointAngles, QuaternionToEuler

MODEL = default_hand_model()


def _joint_data(n=40, seed=0):
    rng = np.random.default_rng(seed)
    lo, hi = MODEL.joint_ranges.T
    angles = lo + rng.uniform(0.1, 0.9, size=(n, 15)) * (hi - lo)
    return MODEL.segment_quaternions(
        angles, root=Rotation.random(n, random_state=seed)
    ).reshape(n, 48)


def _euler_data(n=40, seed=0):
    return (
        Rotation.random(2 * n, random_state=seed)
        .as_quat(scalar_first=True)
        .reshape(n, 8)
    )


CASES = [
    pytest.param((JointAngles(), _joint_data, 15), id="JointAngles"),
    pytest.param((QuaternionToEuler(), _euler_data, 6), id="QuaternionToEuler"),
    pytest.param(
        (QuaternionToEuler(seq="ZXY", degrees=False), _euler_data, 6),
        id="QuaternionToEuler-rad",
    ),
]


@pytest.fixture(params=CASES)
def case(request):
    est, make, n_out = request.param
    return clone(est), make, n_out


def test_fit_returns_self_and_sets_n_features_in(case):
    est, make, n_out = case
    X = make()
    assert est.fit(X) is est
    assert est.n_features_in_ == X.shape[1]
    assert est.transform(X).shape == (len(X), n_out)


def test_unfitted_transform_raises(case):
    est, make, _ = case
    with pytest.raises(NotFittedError):
        est.transform(make())


def test_params_untouched_by_fit_and_clone_works(case):
    est, make, _ = case
    before = est.get_params()
    est.fit(make())
    after = est.get_params()
    assert before.keys() == after.keys()
    assert all(before[k] is after[k] or before[k] == after[k] for k in before)
    assert not hasattr(clone(est), "n_features_in_")


def test_fit_idempotent_and_deterministic(case):
    est, make, _ = case
    X = make()
    first = clone(est).fit(X).transform(X)
    again = est.fit(make(seed=1)).fit(X).transform(X)
    np.testing.assert_array_equal(first, again)


def test_subset_and_sample_order_invariance(case):
    est, make, _ = case
    X = make()
    est.fit(X)
    full = est.transform(X)
    perm = np.random.default_rng(0).permutation(len(X))
    np.testing.assert_allclose(est.transform(X[perm]), full[perm], atol=1e-12)
    np.testing.assert_allclose(
        np.vstack([est.transform(X[i : i + 7]) for i in range(0, len(X), 7)]),
        full,
        atol=1e-12,
    )
    np.testing.assert_allclose(est.transform(X[5:6]), full[5:6], atol=1e-12)


def test_pickle_round_trip(case):
    est, make, _ = case
    X = make()
    est.fit(X)
    again = pickle.loads(pickle.dumps(est))
    np.testing.assert_array_equal(again.transform(X), est.transform(X))


def test_dtypes_and_memory_layouts(case):
    est, make, _ = case
    X = make()
    reference = clone(est).fit(X).transform(X)
    for variant in (
        X.astype(np.float32),
        np.asfortranarray(X),
        create_memmap_backed_data(X),
        X.tolist(),
    ):
        out = clone(est).fit(variant).transform(variant)
        assert out.dtype == np.float64
        np.testing.assert_allclose(out, reference, atol=1e-3)


def test_nan_inf_and_wrong_width_raise(case):
    est, make, _ = case
    X = make()
    est.fit(X)
    for bad_value in (np.nan, np.inf):
        bad = X.copy()
        bad[3, 2] = bad_value
        with pytest.raises(ValueError, match="NaN|infinity"):
            est.transform(bad)
        with pytest.raises(ValueError, match="NaN|infinity"):
            clone(est).fit(bad)
    with pytest.raises(ValueError, match="features"):
        est.transform(X[:, :-4])
    with pytest.raises(ValueError, match="2D array"):
        est.transform(X[0])


def test_single_sample_fit(case):
    est, make, n_out = case
    X = make()[:1]
    assert est.fit(X).transform(X).shape == (1, n_out)


def test_pandas_feature_names(case):
    pd = pytest.importorskip("pandas")
    est, make, n_out = case
    X = make()
    cols = [f"s{i // 4}_q{'wxyz'[i % 4]}" for i in range(X.shape[1])]
    est.fit(pd.DataFrame(X, columns=cols))
    assert list(est.feature_names_in_) == cols
    assert len(est.get_feature_names_out()) == n_out
    with pytest.warns(UserWarning, match="feature names"):
        est.transform(X)


def test_pipeline_consistency(case):
    est, make, _ = case
    X = make()
    pipe = make_pipeline(est, StandardScaler()).fit(X)
    np.testing.assert_allclose(
        pipe.transform(X), StandardScaler().fit_transform(clone(est).fit_transform(X))
    )
