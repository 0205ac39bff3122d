"""handtool._quaternion, the shared (w, x, y, z) kernels, against scipy's Rotation."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation, Slerp

from handtool import _quaternion as q4

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
quats = arrays(np.float64, (5, 4), elements=st.floats(-1.0, 1.0)).filter(
    lambda q: np.all(np.linalg.norm(q, axis=1) > 0.1)
)
rotvecs = arrays(np.float64, (6, 3), elements=st.floats(-3.0, 3.0))
TAIT_BRYAN = ["xyz", "xzy", "yxz", "yzx", "zxy", "zyx", "XYZ", "XZY", "YXZ", "YZX"]
TAIT_BRYAN += ["ZXY", "ZYX"]
PROPER_EULER = ["xyx", "xzx", "yxy", "yzy", "zxz", "zyz", "XYX", "ZXZ", "YZY"]


def _scipy(q):
    return Rotation.from_quat(q, scalar_first=True)


def _unit(q):
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _same_rotation(a, b, tol=1e-9):
    return np.all(np.abs(np.abs(np.sum(_unit(a) * _unit(b), axis=-1)) - 1.0) < tol)


def _assert_same_angles(a, b, period, atol):
    """Equal angles, +-180 deg (or +-pi) being the same angle."""
    d = (np.asarray(a) - b + period / 2) % period - period / 2
    np.testing.assert_allclose(d, 0.0, atol=atol)


def _components(q):
    return tuple(np.ascontiguousarray(q[..., k]) for k in range(4))


# ------------------------------------------------------------------ products
@given(quats, quats)
def test_qmul_and_its_component_form_match_scipy(p, q):
    p, q = _unit(p), _unit(q)
    ref = (_scipy(p) * _scipy(q)).as_quat(scalar_first=True)
    assert _same_rotation(q4.qmul(p, q), ref)
    comps = np.stack(q4.mul_components(_components(p), _components(q)), axis=-1)
    np.testing.assert_array_equal(comps, q4.qmul(p, q))


def test_qmul_broadcasts_and_keeps_the_sign():
    a = Rotation.random(6, random_state=1).as_quat(scalar_first=True).reshape(2, 3, 4)
    b = Rotation.random(3, random_state=2).as_quat(scalar_first=True)
    out = q4.qmul(a, b)
    assert out.shape == (2, 3, 4) and out.dtype == np.float64
    np.testing.assert_array_equal(q4.qmul(a, -b), -out)  # no canonicalisation
    np.testing.assert_array_equal(q4.qmul([1.0, 0, 0, 0], b), b)


@given(quats)
def test_qconj_is_the_inverse_and_qcanonical_the_same_rotation(q):
    q = _unit(q)
    np.testing.assert_allclose(
        _scipy(q4.qconj(q)).as_matrix(), _scipy(q).inv().as_matrix(), atol=1e-12
    )
    c = q4.qcanonical(q)
    assert np.all(c[:, 0] >= 0.0) and _same_rotation(c, q)
    np.testing.assert_array_equal(np.abs(c), np.abs(q))


@given(quats, arrays(np.float64, (5, 3), elements=finite))
def test_qrotate_and_its_component_form_match_scipy(q, v):
    q = _unit(q)
    got = q4.qrotate(q, v)
    np.testing.assert_allclose(
        got, _scipy(q).apply(v), atol=1e-9 * (1 + np.abs(v).max())
    )
    comps = q4.rotate_components(_components(q), (v[:, 0], v[:, 1], v[:, 2]))
    np.testing.assert_array_equal(np.stack(comps, axis=-1), got)


# ------------------------------------------------------------ axis and Euler
@given(st.sampled_from("xyzXYZ"), arrays(np.float64, 7, elements=st.floats(-7, 7)))
def test_qaxis_matches_scipy(axis, angle):
    ref = Rotation.from_euler(axis.lower(), angle[:, None]).as_quat(scalar_first=True)
    assert _same_rotation(q4.qaxis(axis, angle), ref)


@given(
    st.sampled_from([*TAIT_BRYAN, "zxz", "ZYZ", "xyx"]),
    arrays(np.float64, (4, 3), elements=st.floats(-3.0, 3.0)),
    st.integers(0, 7),
)
def test_qfrom_euler_matches_scipy(seq, angles, zero_columns):
    for k in range(3):  # all-zero columns take a shortcut: cover it
        if zero_columns >> k & 1:
            angles[:, k] = 0.0
    ref = Rotation.from_euler(seq, angles).as_quat(scalar_first=True)
    assert _same_rotation(q4.qfrom_euler(seq, angles), ref)


@given(
    st.sampled_from(["x", "y", "z"]),
    quats,
    arrays(np.float64, 5, elements=st.floats(-3.0, 3.0)),
    st.booleans(),
)
def test_axis_mul_components_is_the_product_with_an_axis_rotation(axis, q, a, right):
    q = _unit(q)
    e = q4.qaxis(axis, a)
    got = q4.axis_mul_components(
        _components(q), axis, np.cos(a / 2), np.sin(a / 2), right=right
    )
    want = q4.qmul(q, e) if right else q4.qmul(e, q)
    np.testing.assert_allclose(np.stack(got, axis=-1), want, atol=1e-15)
    alone = q4.axis_mul_components(None, axis, np.cos(a / 2), np.sin(a / 2), right=1)
    np.testing.assert_allclose(np.stack(alone, axis=-1), e, atol=1e-15)


def test_euler_components_of_no_angles_is_the_identity():
    w, x, y, z = q4.euler_components("xyz", [None, None, None], 3)
    assert np.all(w == 1.0) and not np.any(np.stack([x, y, z]))


# ----------------------------------------------------- exp, log, slerp, angle
@given(rotvecs)
def test_qexp_qlog_match_scipy(v):
    q = q4.qexp(v)
    np.testing.assert_allclose(q, Rotation.from_rotvec(v).as_quat(scalar_first=True))
    back = q4.qlog(q)
    np.testing.assert_allclose(back, _scipy(q).as_rotvec(), atol=1e-12)
    assert np.all(np.linalg.norm(back, axis=1) <= np.pi + 1e-9)


def test_qlog_takes_the_short_way_and_small_angles_are_exact():
    b = Rotation.random(200, random_state=2)
    qb = b.as_quat(scalar_first=True)
    qb[::3] *= -1  # the other sign of the same rotation
    np.testing.assert_allclose(q4.qlog(qb), b.as_rotvec(), atol=1e-12)
    rv = np.random.default_rng(0).normal(size=(50, 3)) * 1e-10
    np.testing.assert_allclose(q4.qlog(q4.qexp(rv)), rv, rtol=1e-12, atol=0)
    np.testing.assert_array_equal(q4.qexp(np.zeros(3)), [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(q4.qlog([1.0, 0.0, 0.0, 0.0]), np.zeros(3))


def test_nan_quaternions_give_nan_without_warnings():
    nan = np.full((2, 4), np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert np.isnan(q4.qlog(nan)).all()
        assert np.isnan(q4.qexp(np.full((2, 3), np.nan))).all()
        assert np.isnan(q4.qmul(nan, [1.0, 0.0, 0.0, 0.0])).all()
        assert np.isnan(q4.qto_euler(nan, "xyz")).all()


def test_qslerp_matches_scipy():
    rng = np.random.default_rng(0)
    a = Rotation.random(200, random_state=1)
    b = Rotation.random(200, random_state=2)
    qa, qb = a.as_quat(scalar_first=True), b.as_quat(scalar_first=True)
    qb[::3] *= -1
    frac = rng.uniform(size=200)
    got = _scipy(q4.qslerp(qa, qb, frac))
    for k in range(0, 200, 37):
        ref = Slerp([0.0, 1.0], Rotation.concatenate([a[k], b[k]]))(frac[k])
        assert (ref.inv() * got[k]).magnitude() < 1e-9
    np.testing.assert_allclose(q4.qslerp(qa, qb, 0.0), qa, atol=1e-12)
    assert _same_rotation(q4.qslerp(qa, qb, np.ones(200)), qb)


# ------------------------------------------------------------------ matrices
@given(quats)
def test_qfrom_matrix_and_qto_matrix_match_scipy(q):
    q = _unit(q)
    m = _scipy(q).as_matrix()
    assert _same_rotation(q4.qfrom_matrix(m), q)
    assert np.all(q4.qfrom_matrix(m)[:, 0] >= 0)
    np.testing.assert_allclose(q4.qto_matrix(q), m, atol=1e-12)
    # quadratic: a scaled quaternion scales the matrix by its squared norm
    np.testing.assert_allclose(q4.qto_matrix(2.0 * q), 4.0 * m, atol=1e-12)


def test_qfrom_frame_builds_the_frame():
    x = np.array([[1.0, 1.0, 0.0], [0.0, 0.0, -2.0]])
    z = np.array([[0.0, 0.0, 5.0], [1.0, 0.0, 0.0]])
    m = _scipy(q4.qfrom_frame(x, z)).as_matrix()
    assert np.allclose(m[:, :, 0], x / np.linalg.norm(x, axis=1, keepdims=True))
    assert np.allclose(m[:, :, 2], z / np.linalg.norm(z, axis=1, keepdims=True))
    assert np.allclose(np.linalg.det(m), 1.0)


@given(st.sampled_from(TAIT_BRYAN + PROPER_EULER), quats, st.booleans())
def test_qto_euler_is_scipys_as_euler(seq, q, degrees):
    rot = _scipy(q)
    ref = rot.as_euler(seq, degrees=degrees, suppress_warnings=True)
    tol = 1e-7 if degrees else 1e-9
    period = 360.0 if degrees else 2 * np.pi
    # scipy's own unit quaternions: the same numbers, gimbal lock included
    unit = rot.as_quat(scalar_first=True)
    _assert_same_angles(q4.qto_euler(unit, seq, degrees=degrees), ref, period, tol)
    # the raw, non-unit ones: the same away from gimbal lock, where scale
    # rounding could tip the choice
    lock = 0.0 if seq[0].lower() == seq[2].lower() else np.pi / 2
    middle = np.abs(rot.as_euler(seq, suppress_warnings=True)[:, 1])
    assume(np.all(np.minimum(np.abs(middle - lock), np.abs(middle - np.pi)) > 1e-5))
    assume(np.all(np.abs(middle - lock) > 1e-5))
    _assert_same_angles(q4.qto_euler(q, seq, degrees=degrees), ref, period, tol)


@pytest.mark.parametrize("seq", ["xyz", "ZYX", "zxz", "XYX"])
def test_qto_euler_at_gimbal_lock_makes_scipys_choice(seq):
    angles = np.array([[30.0, 90.0, 0.0], [0.0, 0.0, 40.0], [10.0, 180.0, 5.0]])
    rot = Rotation.from_euler(seq, angles, degrees=True)
    q = rot.as_quat(scalar_first=True)
    ref = rot.as_euler(seq, degrees=True, suppress_warnings=True)
    _assert_same_angles(q4.qto_euler(q, seq), ref, 360.0, 1e-6)
    assert np.isnan(q4.qto_euler(np.full((1, 4), np.nan), seq)).all()
    with pytest.raises(ValueError, match="seq='xxy'"):
        q4.qto_euler(q, "xxy")


@given(st.sampled_from(TAIT_BRYAN), quats)
def test_euler_plan_matches_scipy(seq, q):
    rot = _scipy(q)
    # from the raw, non-unit quaternions with the plan's two products
    m, columns = q4.euler_plan(seq)
    e = ((q @ m).reshape(len(q), 5, 4) * q[:, None, :]).sum(-1)
    outer = np.arctan2(e[:, :2], e[:, 2:4])
    middle = np.arcsin(np.clip(e[:, 4] / np.sum(q * q, axis=1), -1.0, 1.0))
    angles = np.column_stack([outer, middle])[:, columns]
    ref = rot.as_euler(seq, suppress_warnings=True)
    # at gimbal lock the split of first and last angle is a choice
    assume(np.all(np.abs(np.abs(ref[:, 1]) - np.pi / 2) > 1e-5))
    _assert_same_angles(angles, ref, 2 * np.pi, 1e-9)


def test_proper_euler_sequences_are_refused_with_a_way_out():
    assert q4.is_tait_bryan("zYx") and not q4.is_tait_bryan("ZXZ")
    with pytest.raises(ValueError, match=r"seq='ZXZ' is not a Tait-Bryan.*qto_euler"):
        q4.euler_plan("ZXZ")
    with pytest.raises(ValueError, match="seq='xyx'"):
        q4.euler_plan("xyx")


@given(quats)
def test_qmean_is_scipys_mean(q):
    ref = _scipy(q).mean().as_quat(canonical=True, scalar_first=True)
    got = q4.qmean(q)
    assert _same_rotation(got[None], ref[None], tol=1e-8)
    assert got[0] >= 0
    assert _same_rotation(q4.qmean(-q)[None], ref[None], tol=1e-8)
