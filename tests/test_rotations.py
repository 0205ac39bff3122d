"""Rotation helpers: properties over random inputs."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from handtool._quaternion import qcanonical
from handtool.rotations import (
    angle_difference,
    check_quaternions,
    geodesic_angle,
    wrap_degrees,
)

finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
angles = arrays(np.float64, st.integers(1, 20), elements=finite)
quat = arrays(np.float64, 4, elements=st.floats(-1, 1)).filter(
    lambda q: np.linalg.norm(q) > 1e-3
)


@given(angles)
def test_wrap_lands_in_half_open_interval(a):
    w = wrap_degrees(a)
    assert np.all(w >= -180.0) and np.all(w < 180.0)
    # same angle: the difference is a whole number of turns
    turns = (a - w) / 360.0
    np.testing.assert_allclose(turns, np.round(turns), atol=1e-6)


@given(angles, angles)
def test_angle_difference_antisymmetric_except_at_180(a, b):
    n = min(len(a), len(b))
    d1 = angle_difference(a[:n], b[:n])
    d2 = angle_difference(b[:n], a[:n])
    away = np.abs(np.abs(d1) - 180.0) > 1e-6
    np.testing.assert_allclose(d1[away], -d2[away], atol=1e-6)


def test_wrap_known_values():
    np.testing.assert_array_equal(
        wrap_degrees([-540.0, -181.0, 0.0, 179.5, 180.0, 359.0]),
        [-180.0, 179.0, 0.0, 179.5, -180.0, -1.0],
    )
    assert np.isnan(wrap_degrees(np.nan))


@given(quat)
def test_canonical_picks_one_representative(q):
    c1, c2 = qcanonical(q), qcanonical(-q)
    np.testing.assert_allclose(c1, c2)
    assert c1[np.argmax(c1 != 0)] > 0


def _rotation(q):
    return Rotation.from_quat(
        check_quaternions(q, norm_tolerance=np.inf), scalar_first=True
    )


@given(quat, quat)
def test_geodesic_angle_symmetric_sign_blind_and_bounded(qa, qb):
    a = _rotation(qa)
    b = _rotation(qb)
    b_neg = _rotation(-qb)
    d = geodesic_angle(a, b)
    assert 0.0 <= d <= 180.0 + 1e-9
    assert d == pytest.approx(geodesic_angle(b, a), abs=1e-6)
    assert d == pytest.approx(geodesic_angle(a, b_neg), abs=1e-6)
    assert geodesic_angle(a * (a.inv() * b), b) < 1e-6


@pytest.mark.parametrize(
    ("q", "message"),
    [
        ([0.0, 0.0, 0.0, 0.0], "zero quaternion"),
        ([np.nan, 0.0, 0.0, 1.0], "NaN"),
        ([2.0, 0.0, 0.0, 0.0], "norm 2"),
        ([1.0, 0.0, 0.0], "4 components"),
    ],
)
def test_check_quaternions_errors_name_the_problem(q, message):
    with pytest.raises(ValueError, match=message):
        check_quaternions(q)


def test_check_quaternions_accepts_q14_rounding():
    raw = np.round(np.array([0.5, 0.5, 0.5, 0.5]) * 2**14) / 2**14 * 1.001
    np.testing.assert_allclose(np.linalg.norm(check_quaternions(raw)), 1.0)


def test_check_quaternions_names_the_labelled_block():
    q = np.tile([1.0, 0.0, 0.0, 0.0], (3, 2, 1))
    q[2, 1] = [0.0, 3.0, 0.0, 0.0]
    with pytest.raises(ValueError, match=r"X\[2\], wrist \(columns 4-7\) = .* norm 3"):
        check_quaternions(q, name="X", labels=["hand", "wrist"])
    with pytest.raises(ValueError, match="one label per entry"):
        check_quaternions(q, labels=["hand"])
