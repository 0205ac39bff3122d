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
        # the best cell is the lowest mean over the folds, one fold per session
        i = s["layers"].index(s["best"][0])
        assert nmse[i, 0] == nmse.min()
        folds = np.asarray(s["nmse_folds"])
        assert s["folds"] == 3 and folds.shape == (2, 1, 3)
        np.testing.assert_allclose(folds.mean(axis=2), nmse, rtol=1e-9)
        np.testing.assert_allclose(folds.std(axis=2), s["nmse_std"], rtol=1e-9)
        assert (folds.std(axis=2) > 0).all()
    # 4 sessions, 1 held out: GroupKFold over the other 3, one fold per session
    assert results.data["cv_folds"] == 3 and len(results.data["train_sessions"]) == 3
    assert not set(results.data["test_sessions"]) & set(results.data["train_sessions"])


def test_table_one_covers_every_model_on_held_out_rows(results, data):
    assert list(results.table) == ["DFNN", "LSTM", "tree", "linear"]
    held_out = [data.session_names.index(n) for n in results.data["test_sessions"]]
    test = np.isin(data.groups, held_out)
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
    assert list(results.splits) == ["DFNN", "tree", "linear", "LSTM"]


def test_the_lstm_gets_a_random_split_of_windows(results, data):
    from handtool.report._models import random_windows

    lstm = results.splits["LSTM"]
    assert len(lstm["random"]["rmse"]) == 4 and np.isfinite(lstm["random"]["nmse"])
    assert lstm["session"]["rmse"] == results.table["LSTM"]["rmse"]
    length = TINY.lstm_params["sequence_length"]
    assert f"windows of {length} rows" in lstm["note"]
    window, test = random_windows(data.groups, length, TINY.random_split, 0)
    # whole windows of consecutive rows of one session, about 20 % of them
    for w in np.unique(window):
        rows = np.flatnonzero(window == w)
        assert np.all(np.diff(rows) == 1) and len(set(data.groups[rows])) == 1
        assert length <= len(rows) < 2 * length
        assert len(set(test[rows])) == 1
    n_windows, n_test = len(np.unique(window)), len(np.unique(window[test]))
    assert n_test == round(TINY.random_split * n_windows)
    assert f"{int(test.sum()):,} test rows in {n_test} windows" in lstm["note"]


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
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []
    # The sweep figure shows the spread over the folds: error bars on the error.
    assert "sd over folds" in text or "spread over the folds" in text


def test_a_failed_report_leaves_no_partial_output(results, tmp_path, monkeypatch):
    from handtool.report import _figures

    def broken(*args, **kwargs):
        raise RuntimeError("drawing failed")

    # The first figures are drawn, then one fails: none of them may stay.
    monkeypatch.setattr(_figures, "stretch_figure", broken)
    with pytest.raises(RuntimeError, match="drawing failed"):
        write_report(results, tmp_path / "out")
    assert list((tmp_path / "out").iterdir()) == []


def test_the_report_uses_the_datas_rate_and_leaves_matplotlib_alone(results, tmp_path):
    import dataclasses

    import matplotlib

    text = write_report(results, tmp_path / "a", figures=False).read_text()
    assert "sampled at 30 Hz have near-copies 33 ms away" in text
    fast = dataclasses.replace(results, data={**results.data, "rate": 50.0})
    text = write_report(fast, tmp_path / "b", figures=False).read_text()
    assert (
        "sampled at 50 Hz have near-copies 20 ms away" in text and "30 Hz" not in text
    )
    before = matplotlib.get_backend()
    matplotlib.use("svg")  # the caller's own (non-interactive) backend
    try:
        write_report(results, tmp_path / "c")
        assert matplotlib.get_backend() == "svg"
    finally:
        matplotlib.use(before)
    assert (tmp_path / "c" / "splits.png").stat().st_size > 5000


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


@pytest.fixture(scope="module")
def raw():
    """Raw sensor quaternions: every IMU's mounting offset is still in them."""
    return make_hand_tool_dataset(
        n_sessions=2,
        duration_s=3.0,
        random_state=4,
        representation="quaternions",
        calibrated=False,
    )


def _rms_error(a, b):
    from handtool.rotations import angle_difference

    return float(np.sqrt(np.mean(angle_difference(a, b) ** 2)))


def test_raw_quaternions_become_calibrated_joint_angles(raw):
    from handtool.datasets import Dataset

    angles = make_hand_tool_dataset(n_sessions=2, duration_s=3.0, random_state=4)
    X, _ = study_arrays(raw)
    assert _rms_error(X, angles.X) < 1.0  # each session with its own static pose
    # The poses are found by session name, whatever the group indices: joined
    # with another data set the sessions get new indices, and the simulator's
    # pose array (one row per group index) no longer lines up.
    other = make_hand_tool_dataset(
        n_sessions=1,
        duration_s=3.0,
        random_state=9,
        representation="quaternions",
        calibrated=False,
    )
    joined = Dataset.concatenate([other, raw])
    assert "static_pose" not in joined.meta
    assert sorted(joined.meta["static_poses"]) == sorted(joined.session_names)
    X_joined, _ = study_arrays(joined)
    first = joined.groups == joined.session_names.index(other.session_names[0])
    np.testing.assert_allclose(X_joined[~first], X, atol=1e-9)
    np.testing.assert_allclose(X_joined[first], study_arrays(other)[0], atol=1e-9)
    swapped = raw.select(np.argsort(-raw.groups, kind="stable"))  # session 1 first
    np.testing.assert_allclose(
        study_arrays(swapped)[0], X[np.argsort(-raw.groups, kind="stable")], atol=1e-9
    )


def test_raw_quaternions_without_a_pose_are_refused(raw):
    plain = raw.select(slice(None))
    del plain.meta["static_pose"]
    with pytest.raises(ValueError, match=r"no static pose for session\(s\) \['"):
        study_arrays(plain)
    one = raw.select(slice(None))
    del one.meta["static_pose"]
    one.meta["static_poses"] = {raw.session_names[0]: raw.meta["static_pose"][0]}
    with pytest.raises(
        ValueError, match=repr([raw.session_names[1]]).replace("[", r"\[")
    ):
        study_arrays(one)
    # Quaternions whose mountings are already removed need no pose.
    calibrated = make_hand_tool_dataset(
        n_sessions=1, duration_s=2.0, random_state=4, representation="quaternions"
    )
    assert calibrated.meta["calibrated"] is True and not calibrated.static_poses
    assert study_arrays(calibrated)[0].shape == (len(calibrated), 15)


def test_aligned_quaternions_train_as_the_teleop_serves():
    """handtool align --representation quaternions, then train: the poses come along."""
    from handtool.alignment import build_dataset
    from handtool.calibration import fit_jaw_calibration
    from handtool.datasets import Dataset, simulate_session

    sims = [
        simulate_session(duration_s=6.0, static_pose_s=2.0, random_state=k)
        for k in (0, 1)
    ]
    jaws = [
        fit_jaw_calibration(s.truth.jaw_gauge.counts([0, 10, 20, 30]), [0, 10, 20, 30])
        for s in sims
    ]
    poses = [s.truth.static_pose for s in sims]
    kw = {"jaw_calibration": jaws, "static_pose": poses, "names": ["a", "b"]}
    quats = build_dataset(sims, representation="quaternions", **kw)
    angles = build_dataset(sims, representation="angles", **kw)
    X, _ = study_arrays(quats)
    np.testing.assert_allclose(X, angles.X, atol=1e-9)
    parts = [
        build_dataset(
            s,
            representation="quaternions",
            **{**kw, "jaw_calibration": j, "static_pose": p, "names": [n]},
        )
        for s, j, p, n in zip(sims, jaws, poses, "ab", strict=True)
    ]
    np.testing.assert_allclose(
        study_arrays(Dataset.concatenate(parts))[0], X, atol=1e-9
    )


def test_bad_inputs_say_what_to_do(data):
    few = data.select(data.groups < 2)
    with pytest.raises(ValueError, match="at least 3: 1 to test and two to train on"):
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


def test_default_test_sessions_are_spread_over_the_session_order():
    from handtool.report._study import _pick_sessions

    six = make_hand_tool_dataset(
        n_sessions=6, duration_s=2.0, rate=10.0, random_state=0
    )
    assert _pick_sessions(six, None, 2).tolist() == [1, 5]
    assert _pick_sessions(six, None, 1).tolist() == [1]
    named = six.session_names[2]
    assert _pick_sessions(six, [named], 2).tolist() == [2]  # named sessions win


def test_a_new_surgeon_fine_tuned_and_from_scratch(results, data):
    ns = results.new_surgeon
    assert ns["seconds"] == [0.0, 5.0, 10.0] and ns["rows"] == [0, 150, 300]
    assert ns["scratch"][0] is None and all(v > 0 for v in ns["scratch"][1:])
    assert all(v > 0 for v in ns["fine_tuned"])
    assert ns["reference"] == pytest.approx(np.mean(results.table["DFNN"]["rmse"]))
    # 0 s: the study's DFNN as trained, scored on the new surgeon's session.
    from handtool.report import study_arrays
    from handtool.report._new_surgeon import new_surgeon_data

    _, test = new_surgeon_data(data, 10.0, 10.0, TINY.random_state)
    pred = results.models["DFNN"].predict(study_arrays(test)[0])
    from handtool.metrics import rmse_per_output

    assert ns["fine_tuned"][0] == pytest.approx(np.mean(rmse_per_output(test.y, pred)))
    # The new surgeon is none of the data's.
    names = {s["name"] for s in data.meta["surgeons"]}
    assert "new-surgeon" not in names


def test_fine_tune_keeps_the_scalers_and_the_original(data):
    from handtool.estimators import make_study_pipeline
    from handtool.report import fine_tune

    X, y = study_arrays(data)[0], data.y
    base = make_study_pipeline("dfnn", n_units=4, max_epochs=2, random_state=0)
    base.fit(X[:200], y[:200])
    before = base.predict(X[:50])
    tuned = fine_tune(base, X[200:400], y[200:400], max_epochs=3)
    np.testing.assert_array_equal(base.predict(X[:50]), before)  # left alone
    assert not np.allclose(tuned.predict(X[:50]), before)
    np.testing.assert_array_equal(tuned.regressor_[0].mean_, base.regressor_[0].mean_)
    np.testing.assert_array_equal(tuned.transformer_.scale_, base.transformer_.scale_)
    assert tuned.regressor_.named_steps["model"].n_epochs_ == 5
    from sklearn.linear_model import LinearRegression

    with pytest.raises(ValueError, match="fine_tune needs a fitted study pipeline"):
        fine_tune(LinearRegression().fit(X, y), X, y)
