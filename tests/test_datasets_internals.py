"""The simulator's building blocks against their references (scipy, closed forms)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from handtool._quaternion import qconj, qmul
from handtool.datasets import Dataset, DeviceClock, JawGauge
from handtool.datasets import _kinematics as kin
from handtool.datasets._signals import UniformSpline, lowpass_noise, soft_clip
from handtool.hand import default_hand_model


def _angle_between(a, b):
    """Largest rotation angle (rad) between two stacks of (w, x, y, z) quaternions."""
    ra = Rotation.from_quat(a.reshape(-1, 4), scalar_first=True)
    rb = Rotation.from_quat(b.reshape(-1, 4), scalar_first=True)
    return (ra.inv() * rb).magnitude().max()


def test_forward_kinematics_matches_the_hand_model():
    model = default_hand_model()
    rng = np.random.default_rng(0)
    angles = rng.uniform(-60.0, 60.0, (50, model.n_joints))
    root = Rotation.random(50, rng=rng)
    ref = model.segment_quaternions(angles, root)
    mine = kin.segment_quaternions(model, angles, root.as_quat(scalar_first=True))
    assert _angle_between(mine, ref) < 1e-9
    plain = kin.segment_quaternions(model, angles)
    assert _angle_between(plain, model.segment_quaternions(angles)) < 1e-9


def test_euler_of_keeps_nan_rows():
    q = np.array([[1.0, 0.0, 0.0, 0.0], [np.nan] * 4])
    out = kin.euler_of(q, "xyz")
    assert np.allclose(out[0], 0.0) and np.isnan(out[1]).all()


# ------------------------------------------------------------------ signals
def test_spline_is_smooth_and_its_derivative_is_right():
    rng = np.random.default_rng(1)
    s = UniformSpline(rng.standard_normal((40, 2)), h=0.1)
    t = np.linspace(0.0, 3.5, 7001)
    x = s(t)
    numeric = np.gradient(x, t, axis=0)
    assert np.allclose(s.derivative(t)[5:-5], numeric[5:-5], atol=1e-3)
    second = np.gradient(numeric, t, axis=0)
    # C2: the curvature changes by at most max|x'''| * dt per step (a few
    # units here); a kink in it at a knot would jump by about |c| / h**2 = 100.
    assert np.abs(np.diff(second[5:-5], axis=0)).max() < 10.0
    # clamped outside its support
    assert np.allclose(s(np.array([-5.0, 100.0])), s(np.array([0.0, s.t_end])))
    with pytest.raises(ValueError, match="4 control points"):
        UniformSpline(np.zeros((3, 1)), h=1.0)


def test_lowpass_noise_has_unit_variance_from_the_start():
    y = lowpass_noise(
        np.random.default_rng(3), 100_000, 3, rate=20.0, cutoff_hz=[0.5, 0.5, 2.0]
    )
    assert np.allclose(y.std(axis=0), 1.0, atol=0.1)
    # the stretch starts stationary: no warm-up transient
    assert np.abs(y[:2000].std(axis=0) - 1.0).max() < 0.35


def test_imu_error_is_about_the_asked_size_and_mostly_shared():
    from handtool.datasets._streams import IMUError

    error = IMUError(np.random.default_rng(4), 12, 600.0, noise_deg=1.0)
    t = np.arange(0.0, 600.0, 0.05)
    e = error(t)
    angle = np.degrees(2.0 * np.arccos(np.clip(np.abs(e[..., 0]), 0.0, 1.0)))
    assert np.sqrt(np.mean(angle**2)) == pytest.approx(1.0, rel=0.15)
    # relative to another sensor, the shared part cancels
    rel = qmul(qconj(e[:, 0]), e[:, 1])
    rel_angle = np.degrees(2.0 * np.arccos(np.clip(np.abs(rel[:, 0]), 0.0, 1.0)))
    assert np.sqrt(np.mean(rel_angle**2)) == pytest.approx(np.sqrt(2 * 0.3), rel=0.15)


@given(arrays(np.float64, 20, elements=st.floats(-500.0, 500.0)))
def test_soft_clip_stays_inside_and_is_identity_in_the_middle(x):
    lo, hi = np.full(20, -10.0), np.full(20, 60.0)
    y = soft_clip(x, lo, hi)
    assert np.all(y >= lo) and np.all(y <= hi)
    middle = (x > -10.0 + 10.5) & (x < 60.0 - 10.5)
    assert np.array_equal(y[middle], x[middle])
    assert np.all(np.diff(y[np.argsort(x)]) >= -1e-12)  # monotone


# ------------------------------------------------------------------ hardware
@given(
    st.floats(-1e5, 1e5),
    st.floats(500.0, 5000.0),
    st.sampled_from([-1.0, 1.0]),
    st.floats(-0.1, 0.1),
    arrays(np.float64, 8, elements=st.floats(0.0, 30.0)),
)
def test_jaw_gauge_round_trip(offset, gain, sign, nonlinearity, jaw):
    gauge = JawGauge(offset=offset, gain=sign * gain, nonlinearity=nonlinearity)
    assert np.allclose(gauge.jaw(gauge.counts(jaw)), jaw, atol=1e-6)


@given(
    st.floats(0.0, 1e5),
    st.floats(-500.0, 500.0),
    arrays(np.float64, 5, elements=st.floats(0.0, 1e4)),
)
def test_device_clock_round_trip(offset, drift, t):
    clock = DeviceClock("board", 100.0, offset_s=offset, drift_ppm=drift)
    assert np.allclose(clock.true_time(clock.device_time(t)), t, atol=1e-7)


# ------------------------------------------------------------------ Dataset
@given(
    st.integers(0, 12),
    st.integers(1, 4),
    st.lists(
        st.text("abcxyz_", min_size=1, max_size=5), min_size=1, max_size=3, unique=True
    ),
)
def test_dataset_save_load_round_trip(n, n_features, names):
    import tempfile
    from pathlib import Path

    rng = np.random.default_rng(n)
    groups = rng.integers(0, len(names), n)
    ds = Dataset(
        X=rng.standard_normal((n, n_features)),
        y=rng.standard_normal((n, 4)),
        groups=groups,
        t=np.arange(n) / 30.0,
        feature_names=[f"f{k}" for k in range(n_features)],
        y_true=rng.standard_normal((n, 4)),
        meta={
            "session_names": names,
            "note": "x",
            "rows": {"mask": rng.integers(0, 3, n)},
            "ref": np.eye(2),
        },
    )
    with tempfile.TemporaryDirectory() as d:
        back = Dataset.load(ds.save(Path(d) / "ds.npz"))
    for key in ("X", "y", "groups", "t", "y_true"):
        assert np.array_equal(getattr(back, key), getattr(ds, key))
    assert back.session_names == tuple(names)
    assert back.meta["note"] == "x" and np.array_equal(back.meta["ref"], np.eye(2))
    assert np.array_equal(back.meta["rows"]["mask"], ds.meta["rows"]["mask"])


def test_dataset_meta_must_be_serialisable(tmp_path):
    ds = Dataset(
        X=np.zeros((1, 1)),
        y=np.zeros((1, 4)),
        groups=[0],
        t=[0.0],
        feature_names=["a"],
        meta={"f": object()},
    )
    with pytest.raises(ValueError, match="JSON-serialisable"):
        ds.save(tmp_path / "x.npz")


# --------------------------------------------------------------------- grip
def test_every_surgeon_closes_the_grip_on_the_same_instrument():
    from handtool.datasets import Surgeon
    from handtool.datasets import _grip as gr
    from handtool.datasets._model import SessionModel
    from handtool.datasets._random import children
    from handtool.datasets._session import _RNG_PARTS

    model = default_hand_model()
    for k in range(4):
        surgeon = Surgeon.random(k)
        rng = children(np.random.default_rng(k), _RNG_PARTS)
        session = SessionModel(model, surgeon, ("suturing",), 5.0, rng)
        rest = session.rest_posture_deg
        seg = session._segments_in_hand(rest[None])
        _, _, phi, aperture = gr.grip_state(model, session.grip, seg)
        # the pads sit on the handles as the instrument needs ...
        assert aperture[0] == pytest.approx(gr.GRIP_REST_MM, abs=1e-4)
        assert np.degrees(phi[0]) == pytest.approx(gr.ROLL_ZERO_DEG, abs=1e-4)
        # ... reached by a modest change of the surgeon's own posture
        change = rest - surgeon.rest_posture_deg
        assert 0.0 < np.abs(change).max() < 15.0
        # which the motion then moves about
        assert np.allclose(session.motion.surgeon.rest_posture_deg, rest)
    # the instrument's jaw: closed and open stops in pad distance, smooth between
    jaw = gr.jaw_from_aperture(np.array([20.0, 22.5, 28.25, 34.0, 40.0]))
    assert jaw.tolist() == pytest.approx([0.0, 0.0, 15.0, 30.0, 30.0])


def test_dataset_lives_in_the_base_layer_and_datasets_re_exports_it():
    import handtool.dataset as base
    import handtool.datasets as sim

    assert sim.Dataset is base.Dataset is Dataset
    assert sim.TARGET_NAMES is base.TARGET_NAMES
    assert sim.TOOL_EULER_SEQ == base.TOOL_EULER_SEQ == "xyz"
