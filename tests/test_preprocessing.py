"""The transformers' behaviour on glove-like data."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation
from sklearn.compose import TransformedTargetRegressor
from sklearn.decomposition import PCA
from sklearn.linear_model import LinearRegression
from sklearn.model_selection import GridSearchCV, GroupKFold
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler

from handtool.hand import default_hand_model
from handtool.preprocessing import (
    AngleEncoder,
    JointAngles,
    JointImportanceSelector,
    QuaternionToEuler,
)

MODEL = default_hand_model()


def random_angles(n, seed=0):
    rng = np.random.default_rng(seed)
    lo, hi = MODEL.joint_ranges.T
    return lo + rng.uniform(0.05, 0.95, size=(n, MODEL.n_joints)) * (hi - lo)


def glove_rows(angles, root=None):
    return MODEL.segment_quaternions(angles, root=root).reshape(len(angles), -1)


def test_joint_angles_recover_the_kinematics():
    angles = random_angles(50)
    X = glove_rows(angles, root=Rotation.random(50, random_state=1))
    out = JointAngles().fit_transform(X)
    np.testing.assert_allclose(out, angles, atol=1e-8)


@given(st.integers(0, 2**31 - 1))
def test_joint_angles_invariant_to_a_global_rotation(seed):
    angles = random_angles(5, seed=seed % 1000)
    X = glove_rows(angles)
    g = Rotation.random(random_state=seed)
    q = Rotation.from_quat(X.reshape(-1, 4), scalar_first=True)
    X_rot = (g * q).as_quat(scalar_first=True).reshape(X.shape)
    ja = JointAngles().fit(X)
    np.testing.assert_allclose(ja.transform(X_rot), ja.transform(X), atol=1e-7)


@given(st.lists(st.booleans(), min_size=12, max_size=12))
def test_joint_angles_blind_to_quaternion_sign(flips):
    angles = random_angles(3)
    X = glove_rows(angles)
    sign = np.repeat(np.where(flips, -1.0, 1.0), 4)
    ja = JointAngles().fit(X)
    np.testing.assert_allclose(ja.transform(X * sign), ja.transform(X), atol=1e-9)


@pytest.mark.parametrize("offset", ["mounting", "heading"])
def test_static_pose_calibration_absorbs_sensor_offsets(offset):
    rng = np.random.default_rng(3)
    angles = random_angles(30)
    segments = MODEL.segment_rotations(angles, root=Rotation.random(30, random_state=2))
    rest = MODEL.segment_rotations(
        np.zeros((4, 15)),
        root=Rotation.from_euler("z", [[30], [31], [29], [30]], degrees=True),
    )
    # Each IMU sits rotated on its segment (mounting, on the right) or has its own
    # world heading (IMU mode, on the left); the hand sensor defines the axes.
    offsets = [Rotation.from_rotvec(rng.normal(scale=0.4, size=3)) for _ in range(12)]
    offsets[MODEL.sensor_index("hand")] = Rotation.identity()
    if offset == "heading":
        offsets = [
            Rotation.from_euler("z", rng.uniform(-180, 180), degrees=True)
            for _ in range(12)
        ]
        offsets[MODEL.sensor_index("hand")] = Rotation.identity()

    def measured(rots):
        if offset == "mounting":
            q = [r * o for r, o in zip(rots, offsets, strict=True)]
        else:
            q = [o * r for r, o in zip(rots, offsets, strict=True)]
        return np.stack([r.as_quat(scalar_first=True) for r in q], axis=1).reshape(
            len(rots[0]), -1
        )

    X, pose = measured(segments), measured(rest)
    raw = JointAngles().fit_transform(X)
    assert np.abs(raw - angles).max() > 5.0  # the offsets matter...
    calibrated = JointAngles(static_pose=pose, offset=offset).fit_transform(X)
    np.testing.assert_allclose(calibrated, angles, atol=1e-6)  # ...and are absorbed
    at_rest = JointAngles(static_pose=pose, offset=offset).fit_transform(pose)
    np.testing.assert_allclose(at_rest, 0.0, atol=1e-6)


@pytest.mark.parametrize(
    ("X", "message"),
    [
        (np.full((2, 48), np.nan), "NaN"),
        (np.ones((2, 47)), "47 columns"),
        (np.ones((2, 48)), "norm 2"),
        (np.zeros((2, 48)), "zero quaternion"),
        (np.ones(48), "2D array"),
    ],
)
def test_joint_angles_bad_input(X, message):
    with pytest.raises(ValueError, match=message):
        JointAngles().fit(X)


def test_joint_angles_names_the_sensor_at_fault():
    X = glove_rows(random_angles(3))
    X[2, 8:12] = [0.0, 0.0, 0.0, 0.0]
    with pytest.raises(ValueError, match=r"X\[2\], th_base \(columns 8-11\)"):
        JointAngles().fit(glove_rows(random_angles(3))).transform(X)


def test_static_pose_of_the_wrong_shape():
    X = glove_rows(random_angles(3))
    with pytest.raises(ValueError, match="static_pose must have shape"):
        JointAngles(static_pose=np.ones(12)).fit(X)


def test_joint_angles_stepper_matches_transform():
    X = glove_rows(random_angles(20), root=Rotation.random(20, random_state=4))
    pose = glove_rows(np.zeros((1, 15)), root=Rotation.random(random_state=5))
    for offset in ("mounting", "heading"):
        ja = JointAngles(static_pose=pose, offset=offset).fit(X)
        stepper = ja._make_stepper()
        expected = ja.transform(X)
        got = np.array([stepper.step(row).copy() for row in X])
        np.testing.assert_allclose(got, expected, atol=1e-9)


def test_joint_angles_in_a_pipeline_with_sklearn_scaler_and_pca():
    angles = random_angles(200)
    X = glove_rows(angles, root=Rotation.random(200, random_state=6))
    y = angles[:, [2, 13]] @ np.array([[1.0, 0.5], [0.2, 1.0]])
    pipe = make_pipeline(
        JointAngles(), StandardScaler(), PCA(n_components=15), LinearRegression()
    )
    pipe.fit(X, y)
    np.testing.assert_allclose(pipe.predict(X), y, atol=1e-6)
    assert list(pipe[:1].get_feature_names_out()) == list(MODEL.joint_names)


def test_quaternion_to_euler_matches_scipy_and_names_columns():
    q = Rotation.random(30, random_state=0).as_quat(scalar_first=True)
    X = np.hstack([q, -q])
    names = ["hand_qw", "hand_qx", "hand_qy", "hand_qz", "a", "b", "c", "d"]
    t = QuaternionToEuler(seq="ZYX").fit(X)
    expected = Rotation.from_quat(q, scalar_first=True).as_euler("ZYX", degrees=True)
    np.testing.assert_allclose(
        t.transform(X), np.hstack([expected, expected]), atol=1e-9
    )
    assert list(t.get_feature_names_out(names)) == [
        "hand_Z",
        "hand_Y",
        "hand_X",
        "q1_Z",
        "q1_Y",
        "q1_X",
    ]
    stepper = t._make_stepper()
    np.testing.assert_allclose(stepper.step(X[3]), t.transform(X[3:4])[0], atol=1e-9)


def test_quaternion_to_euler_rejects_bad_seq_and_width():
    q = Rotation.random(3, random_state=0).as_quat(scalar_first=True)
    with pytest.raises(ValueError, match="seq='xxz'"):
        QuaternionToEuler(seq="xxz").fit(q)
    with pytest.raises(ValueError, match="multiple of 4"):
        QuaternionToEuler().fit(q[:, :3])


finite_angles = st.floats(-1e4, 1e4, allow_nan=False)


@given(
    st.lists(
        st.tuples(finite_angles, finite_angles, st.floats(0, 30)),
        min_size=1,
        max_size=30,
    )
)
def test_angle_encoder_round_trip(rows):
    y = np.array(rows)
    enc = AngleEncoder(angle_columns=[0, 1]).fit(y)
    back = enc.inverse_transform(enc.transform(y))
    np.testing.assert_allclose(
        np.cos(np.radians(back[:, :2] - y[:, :2])), 1.0, atol=1e-9
    )
    np.testing.assert_allclose(back[:, 2], y[:, 2])
    assert np.all(back[:, :2] >= -180) and np.all(back[:, :2] < 180)


def test_angle_encoder_lets_a_regressor_learn_across_the_wrap():
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, size=(400, 1))
    yaw = (
        np.degrees(np.arctan2(np.sin(3 * x[:, 0]), np.cos(3 * x[:, 0]))) * 0
        + 175
        + 20 * x[:, 0]
    )
    yaw = (yaw + 180) % 360 - 180  # crosses +-180
    X = np.c_[np.sin(np.radians(yaw)), np.cos(np.radians(yaw))]  # informative features
    plain = LinearRegression().fit(X, yaw)
    wrapped = TransformedTargetRegressor(
        regressor=LinearRegression(), transformer=AngleEncoder()
    ).fit(X, yaw)
    err_plain = np.abs(((plain.predict(X) - yaw) + 180) % 360 - 180).mean()
    err_wrapped = np.abs(((wrapped.predict(X) - yaw) + 180) % 360 - 180).mean()
    assert err_wrapped < 1e-6 < 10.0 < err_plain


def test_angle_encoder_bad_columns():
    with pytest.raises(ValueError, match="outside 0..1"):
        AngleEncoder(angle_columns=[5]).fit(np.zeros((3, 2)))
    enc = AngleEncoder().fit(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="expects 4 columns"):
        enc.inverse_transform(np.zeros((3, 3)))


def test_angle_encoder_inverse_stepper():
    y = np.array([[179.0, -120.0, 12.0]])
    enc = AngleEncoder(angle_columns=[0, 1]).fit(y)
    step = enc._make_inverse_stepper()
    np.testing.assert_allclose(step.step(enc.transform(y)[0]), y[0])


def _importance_data(seed=0, n=600):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, 8))
    y = np.c_[
        2 * X[:, 1] + X[:, 1] ** 2, np.sin(2 * X[:, 5]) + 0.5 * X[:, 1], X[:, 6] * 3
    ]
    return X, y + 0.05 * rng.normal(size=y.shape)


@pytest.mark.parametrize("method", ["mdi", "permutation"])
def test_importance_finds_the_informative_joints(method):
    X, y = _importance_data()
    sel = JointImportanceSelector(method=method, k=3, random_state=0).fit(X, y)
    assert sorted(sel.get_support(indices=True)) == [1, 5, 6]
    assert sel.importances_.shape == (3, 8)
    assert sel.importances_[0].argmax() == 1 and sel.importances_[2].argmax() == 6
    assert sel.transform(X).shape == (600, 3)


def test_permutation_importance_holds_out_whole_sessions():
    X, y = _importance_data()
    groups = np.repeat(np.arange(6), 100)
    sel = JointImportanceSelector(k=2, random_state=0).fit(X, y, groups=groups)
    assert set(sel.get_support(indices=True)) <= {1, 5, 6}
    with pytest.raises(ValueError, match="one entry per row"):
        JointImportanceSelector().fit(X, y, groups=groups[:-1])


def test_importance_k_in_grid_search_with_groups():
    X, y = _importance_data(n=300)
    pipe = make_pipeline(
        StandardScaler(),
        JointImportanceSelector(method="mdi", random_state=0),
        LinearRegression(),
    )
    search = GridSearchCV(
        pipe, {"jointimportanceselector__k": [1, 3, 8]}, cv=GroupKFold(3)
    )
    search.fit(X, y, groups=np.repeat(np.arange(3), 100))
    assert search.best_params_["jointimportanceselector__k"] in (3, 8)
    assert (
        search.cv_results_["mean_test_score"][0]
        < search.cv_results_["mean_test_score"][1]
    )


def test_importance_mdi_needs_a_tree():
    X, y = _importance_data(n=50)
    with pytest.raises(ValueError, match="feature_importances_"):
        JointImportanceSelector(method="mdi", estimator=LinearRegression()).fit(X, y)


def test_angle_encoder_forward_stepper():
    y = np.array([[179.0, -120.0, 12.0], [3.0, 4.0, 5.0]])
    enc = AngleEncoder(angle_columns=[0, 2]).fit(y)
    step = enc._make_stepper()
    for row in y:
        np.testing.assert_allclose(step.step(row), enc.transform(row[None])[0])


def test_joint_angles_stepper_answers_nan_for_a_bad_sensor():
    X = glove_rows(random_angles(3))
    stepper = JointAngles().fit(X)._make_stepper()
    assert np.isfinite(stepper.step(X[0])).all()
    for scale in (0.0, 0.3, 1.2):
        bad = X[1].copy()
        bad[20:24] *= scale
        assert np.isnan(stepper.step(bad)).all()
    np.testing.assert_allclose(
        stepper.step(X[2]), JointAngles().fit(X).transform(X[2:3])[0]
    )


def test_failed_refit_leaves_the_previous_fit_intact():
    X = glove_rows(random_angles(5))
    ja = JointAngles().fit(X)
    before = ja.transform(X)
    with pytest.raises(ValueError, match="44 columns"):
        ja.fit(X[:, :44])
    with pytest.raises(ValueError, match="static_pose must have shape"):
        ja.set_params(static_pose=np.ones(5)).fit(X)
    assert ja.n_features_in_ == 48
    np.testing.assert_array_equal(ja.set_params(static_pose=None).transform(X), before)
