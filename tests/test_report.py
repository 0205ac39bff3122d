"""The reproduction study: its analyses, its report, its failure messages."""

from __future__ import annotations

import json

import numpy as np
import pytest

from handtool.datasets import make_hand_tool_dataset
from handtool.report import (
    PALETTE,
    StudyConfig,
    run_study,
    study_arrays,
    write_report,
)

TINY = StudyConfig.quick(
    layers=[1, 2],
    units=[4],
    max_epochs=2,
    baselines=["tree", "linear"],
    importance_repeats=1,
    stretch_s=3.0,
)


@pytest.fixture(scope="module")
def data():
    return make_hand_tool_dataset(n_sessions=4, duration_s=10.0, random_state=1)


@pytest.fixture(scope="module")
def results(data):
    return run_study(data, config=TINY, progress=False)


def test_config_validates_and_sorts():
    assert StudyConfig(layers=[3, 1, 3]).layers == (1, 3)
    with pytest.raises(ValueError, match="layers must be a non-empty sequence"):
        StudyConfig(layers=[])
    with pytest.raises(ValueError, match="baselines \\['forest'\\] are not known"):
        StudyConfig(baselines=["forest"])
    with pytest.raises(ValueError, match="random_split"):
        StudyConfig(random_split=1.5)
    assert (
        StudyConfig.quick().max_epochs
        < StudyConfig.demo().max_epochs
        < StudyConfig().max_epochs
    )


def test_sweep_grids_and_best_architecture(results):
    for name in ("dfnn", "lstm"):
        s = results.sweep[name]
        assert s["layers"] == [1, 2] and s["units"] == [4]
        nmse = np.asarray(s["nmse"])
        assert nmse.shape == (2, 1) and np.isfinite(nmse).all() and (nmse > 0).all()
        assert (np.asarray(s["step_us"]) > 0).all()
        # the best cell is the lowest validation error
        i = s["layers"].index(s["best"][0])
        assert nmse[i, 0] == nmse.min()
    assert results.data["validation_sessions"] == [results.data["train_sessions"][-1]]
    assert not set(results.data["test_sessions"]) & set(results.data["train_sessions"])


def test_table_one_covers_every_model_on_held_out_rows(results, data):
    assert list(results.table) == ["DFNN", "LSTM", "tree", "linear"]
    test = data.groups == data.groups.max()
    assert results.data["test_rows"] == int(test.sum())
    for row in results.table.values():
        assert len(row["rmse"]) == len(row["r2_test"]) == len(row["r2_train"]) == 4
        assert all(v > 0 for v in row["rmse"])
        assert row["predict_us"] > 0 and row["step_us"] > 0
    # the linear model's numbers are its own predictions on the held-out rows
    from handtool.metrics import rmse_per_output

    pred = results.models["linear"].predict(study_arrays(data)[0][test])
    np.testing.assert_allclose(
        results.table["linear"]["rmse"], rmse_per_output(data.y[test], pred)
    )
    assert "roll" in results.table_text and "sklearn MLP" not in results.table_text
    # simulated data know their truth: the floor is the measurement noise
    assert results.noise_floor is not None
    assert max(results.noise_floor["rmse"]) < min(
        min(r["rmse"]) for r in results.table.values()
    )


def test_importance_heat_maps_and_top_joints(results):
    imp = results.importance
    for method in ("mdi", "permutation"):
        m = np.asarray(imp[method])
        assert m.shape == (4, 15)
        assert len(imp["top"][method]) == TINY.n_select
        assert set(imp["top"][method]) <= set(imp["feature_names"])
    np.testing.assert_allclose(np.asarray(imp["mdi"]).sum(axis=1), 1.0)
    assert results.reduced["inputs"]["top joints"] == imp["top"]["permutation"]


def test_reduced_inputs_and_stretch(results):
    for variant in ("all joints", "top joints", "principal components"):
        assert set(results.reduced[variant]) == {"DFNN", "LSTM"}
        assert all(np.isfinite(v["nmse"]) for v in results.reduced[variant].values())
    s = results.stretch
    assert s["session"] == results.data["test_sessions"][0]
    assert 0 < len(s["t"]) <= 3.0 * 30 + 1
    assert np.asarray(s["measured"]).shape == (len(s["t"]), 4)
    assert set(s["pred"]) == {"DFNN", "LSTM"}


def test_a_random_split_flatters_the_tree(results):
    tree = results.splits["tree"]
    # neighbours 33 ms apart end up on both sides of a random split
    assert np.mean(tree["random"]["rmse"]) < np.mean(tree["session"]["rmse"])
    assert (
        results.splits["LSTM"]["random"] is None
        and "sequence" in results.splits["LSTM"]["note"]
    )


def test_write_report_markdown_figures_and_json(results, tmp_path):
    path = write_report(results, tmp_path, preamble="Data from the test suite.")
    text = path.read_text()
    for heading in ("## 1.", "## 2. Table 1", "## 3.", "## 4.", "## 5.", "## 6."):
        assert heading in text
    assert "Data from the test suite." in text
    for name in ("sweep", "importance", "reduced", "stretch", "splits"):
        png = tmp_path / f"{name}.png"
        assert f"]({name}.png)" in text
        assert (
            png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
        )
    back = json.loads((tmp_path / "results.json").read_text())
    assert back["table"]["tree"]["rmse"] == pytest.approx(results.table["tree"]["rmse"])
    assert back["config"]["layers"] == [1, 2]
    no_figures = write_report(results, tmp_path / "plain", figures=False)
    assert ".png" not in no_figures.read_text()


def test_palette_is_okabe_ito():
    assert PALETTE[:3] == ("#0072B2", "#E69F00", "#009E73")


def test_quaternion_data_become_the_same_joint_angles():
    angles = make_hand_tool_dataset(n_sessions=2, duration_s=3.0, random_state=4)
    quats = make_hand_tool_dataset(
        n_sessions=2, duration_s=3.0, random_state=4, representation="quaternions"
    )
    X, names = study_arrays(quats)
    assert names == angles.feature_names
    np.testing.assert_allclose(X, angles.X, atol=1e-6)


def test_bad_inputs_say_what_to_do(data):
    few = data.select(data.groups < 2)
    with pytest.raises(ValueError, match="at least 3: 1 to test, one to choose"):
        run_study(few, config=TINY, progress=False)
    with pytest.raises(ValueError, match="'nope' is not in the data set"):
        run_study(data, config=TINY, test_sessions=["nope"], progress=False)
    with pytest.raises(ValueError, match="leaves 1 session"):
        run_study(data, config=TINY, test_sessions=[0, 1, 2], progress=False)
    odd = make_hand_tool_dataset(n_sessions=3, duration_s=2.0, random_state=0)
    odd.X = odd.X[:, :7]
    odd.feature_names = odd.feature_names[:7]
    with pytest.raises(ValueError, match="has 7 feature columns"):
        run_study(odd, config=TINY, progress=False)
