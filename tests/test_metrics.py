"""Wrap-aware metrics and the Table 1 report."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from sklearn.metrics import mean_squared_error, r2_score

from handtool.metrics import (
    geodesic_error,
    normalized_mse,
    r2_per_output,
    regression_report,
    rmse_per_output,
)

deg = st.floats(-720, 720, allow_nan=False)


@given(
    arrays(np.float64, (8, 3), elements=deg), arrays(np.float64, (8, 3), elements=deg)
)
def test_wrap_aware_rmse_is_symmetric_and_periodic(a, b):
    np.testing.assert_allclose(rmse_per_output(a, b), rmse_per_output(b, a), atol=1e-9)
    np.testing.assert_allclose(
        rmse_per_output(a, b), rmse_per_output(a + 360.0, b - 720.0), atol=1e-6
    )
    assert np.all(rmse_per_output(a, b) <= 180.0)


def test_matches_sklearn_away_from_the_wrap():
    rng = np.random.default_rng(0)
    y = rng.uniform(-60, 60, size=(200, 4))
    p = y + rng.normal(scale=5, size=y.shape)
    np.testing.assert_allclose(
        rmse_per_output(y, p),
        np.sqrt(mean_squared_error(y, p, multioutput="raw_values")),
    )
    np.testing.assert_allclose(
        r2_per_output(y, p), r2_score(y, p, multioutput="raw_values"), atol=1e-3
    )
    np.testing.assert_allclose(
        normalized_mse(y, p, multioutput="raw_values"),
        1 - r2_score(y, p, multioutput="raw_values"),
        atol=1e-3,
    )


def test_yaw_across_the_wrap_is_not_a_358_degree_error():
    y = np.array([[179.0], [-179.0], [178.0]])
    p = np.array([[-179.0], [179.0], [-178.0]])
    np.testing.assert_allclose(rmse_per_output(y, p), [np.sqrt((4 + 4 + 16) / 3)])
    assert rmse_per_output(y, p, wrap=False)[0] > 300


def test_geodesic_error_is_convention_free():
    a = np.array([[10.0, 20.0, 30.0, 5.0]])
    assert geodesic_error(a, a)[0] == pytest.approx(0.0, abs=1e-6)
    b = a.copy()
    b[0, 2] += 10.0
    assert geodesic_error(a, b)[0] == pytest.approx(10.0, abs=1e-6)


def test_bad_shapes_and_nans():
    with pytest.raises(ValueError, match="same shape"):
        rmse_per_output(np.zeros((3, 2)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="NaN"):
        r2_per_output([[np.nan]], [[1.0]])
    with pytest.raises(ValueError, match="multioutput"):
        rmse_per_output([1.0], [1.0], multioutput="variance_weighted")


def test_regression_report_compares_models():
    rng = np.random.default_rng(1)
    y = rng.uniform(-40, 40, size=(100, 4))
    good, bad = (
        y + rng.normal(scale=2, size=y.shape),
        y + rng.normal(scale=10, size=y.shape),
    )
    text = regression_report(
        y,
        {"DFNN": good, "tree": bad},
        y_train=y,
        y_train_pred={"DFNN": y, "tree": good},
        predict_time={"DFNN": 1.6e-4, "tree": 2e-5},
    )
    lines = text.splitlines()
    assert lines[0].split()[:2] == ["model", "output"]
    assert [ln.split()[0] for ln in lines[2:]].count("DFNN") == 1
    assert any(ln.split()[:2] == ["tree", "roll"] for ln in lines)
    assert "0.16" in text  # ms
    d = regression_report(y, {"DFNN": good}, output_dict=True)
    assert d["DFNN"]["yaw"]["rmse"] == pytest.approx(rmse_per_output(y, good)[2])
    assert np.isnan(d["DFNN"]["yaw"]["r2_train"])
    with pytest.raises(ValueError, match="3 names for 4 outputs"):
        regression_report(y, good, target_names=["a", "b", "c"])


def test_r2_of_a_constant_target_is_nan_and_the_report_says_why():
    """A jaw clipped to 30 deg: rounding left ss_tot at 1e-26, r2 was -1.8e28."""
    import warnings

    from handtool.exceptions import DataWarning
    from handtool.metrics import check_data, constant_outputs, regression_report

    rng = np.random.default_rng(0)
    y = np.column_stack([rng.uniform(-40, 40, 200), np.full(200, 30.0)])
    pred = y + rng.normal(0, 1, y.shape)
    r2 = r2_per_output(y, pred)
    assert np.isnan(r2[1]) and 0.9 < r2[0] < 1.0
    assert constant_outputs(y).tolist() == [False, True]
    text = regression_report(y, pred, target_names=["roll", "jaw"])
    assert "r2 test of jaw is undefined" in text and "30.00 on every test row" in text
    assert "e+" not in text
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        found = check_data(
            y[:, :1], y, groups=np.repeat([0, 1], 100), target_names=["roll", "jaw"]
        )
        check_data(np.ones((1, 3)), y[:1], what="training data")
        check_data(np.ones((5, 3)), rng.normal(size=(5, 2)), what="training data")
    assert len(found) == 2 and all("jaw is 30.00" in m for m in found)
    messages = [str(w.message) for w in caught if w.category is DataWarning]
    assert any("1 row(s)" in m for m in messages)
    assert any("every input of the training data is constant" in m for m in messages)
