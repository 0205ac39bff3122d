"""Every handoff between Python and the command line, both ways."""

from __future__ import annotations

import io
import warnings

import numpy as np
import pandas as pd
import pytest
from sklearn.linear_model import LinearRegression, Ridge

from handtool.cli import main
from handtool.cli._common import LineProgress, progress
from handtool.datasets import Dataset, make_hand_tool_dataset
from handtool.estimators import (
    DFNNRegressor,
    LSTMRegressor,
    fit_progress,
    make_study_pipeline,
    save_model,
)
from handtool.estimators._pipeline import SessionTargetRegressor
from handtool.recording import write_session
from handtool.streaming import make_glove_stepper, make_stepper
from recording_helpers import make_streams


@pytest.fixture(autouse=True)
def _quiet(monkeypatch):
    monkeypatch.setenv("HANDTOOL_PROGRESS", "0")


def _flat_err(capsys):
    return " ".join(capsys.readouterr().err.split())


# ------------------------------------------------------------ steppers
def test_a_stepper_fed_the_wrong_rows_says_which_stepper_to_use(tmp_path, capsys):
    rng = np.random.default_rng(0)
    angles = Ridge().fit(rng.normal(size=(30, 15)), rng.normal(size=(30, 4)))
    with pytest.raises(ValueError, match=r"glove frame.*make_glove_stepper"):
        make_stepper(angles).step(np.tile([1.0, 0, 0, 0], 12))
    quats = Ridge().fit(rng.normal(size=(30, 48)), rng.normal(size=(30, 4)))
    with pytest.raises(ValueError, match=r"15 joint angles.*glove frames"):
        make_glove_stepper(quats).step(np.zeros(15))
    # at the command line: a model of neither says what teleop needs
    odd = save_model(
        Ridge().fit(rng.normal(size=(30, 7)), rng.normal(size=(30, 4))),
        tmp_path / "odd.handtool",
    )
    assert main(["teleop", str(odd), "--simulate", "--max-frames", "1"]) == 1
    err = _flat_err(capsys)
    assert "takes 7 input columns" in err and "15 joint angles" in err
    quat_model = save_model(quats, tmp_path / "q.handtool")
    pose = tmp_path / "pose.json"
    pose.write_text("{}")
    assert main(["teleop", str(quat_model), "--simulate", "--pose", str(pose)]) == 1
    err = _flat_err(capsys)
    assert "--pose" in err and "static_pose" not in err


# ---------------------------------------------------------------- LSTM
def test_an_lstm_fitted_on_sessions_warns_when_predicting_without_them():
    rng = np.random.default_rng(0)
    X, y, g = rng.normal(size=(60, 2)), rng.normal(size=60), np.repeat([0, 1], 30)
    lstm = LSTMRegressor(sequence_length=10, burn_in=2, n_units=3, max_epochs=1)
    lstm.fit(X, y, groups=g)
    with pytest.warns(UserWarning, match="all 60 rows are taken as one session"):
        lstm.predict(X)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        lstm.predict(X, groups=g)
        lstm.fit(X, y).predict(X)  # fitted as one session: nothing to say


# ------------------------------------------------ SessionTargetRegressor
def test_the_study_pipeline_speaks_pandas():
    ds = make_hand_tool_dataset(n_sessions=1, duration_s=2.0, random_state=0)
    X = pd.DataFrame(ds.X, columns=ds.feature_names)
    y = pd.DataFrame(ds.y, columns=ds.target_names)
    plain = make_study_pipeline("linear").fit(X, y)
    assert plain.target_names_ == list(ds.target_names)
    assert isinstance(plain.predict(X), np.ndarray)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # feature names flow through, unwarned
        model = make_study_pipeline("linear").set_output(transform="pandas")
        pred = model.fit(X, y).predict(X.iloc[5:8])
    assert list(pred.columns) == list(ds.target_names)
    assert list(pred.index) == [5, 6, 7]
    scaled = model.regressor_.named_steps["scale"].transform(X)
    assert list(scaled.columns) == list(ds.feature_names)
    with pytest.raises(ValueError, match="'polars'"):
        model.set_output(transform="polars")
    bare = SessionTargetRegressor(regressor=LinearRegression()).fit(ds.X, ds.y)
    assert not hasattr(bare, "target_names_")


# --------------------------------------------------------------- CSV
def test_a_csv_reads_back_and_trains(tmp_path, capsys):
    ds = make_hand_tool_dataset(n_sessions=2, duration_s=3.0, random_state=0)
    path = ds.to_csv(tmp_path / "d.csv")
    back = Dataset.from_csv(path)
    np.testing.assert_allclose(back.X, ds.X, rtol=1e-8)
    np.testing.assert_allclose(back.y_true, ds.y_true, rtol=1e-8)
    assert back.session_names == tuple(ds.session_names)
    np.testing.assert_array_equal(back.groups, ds.groups)
    out = tmp_path / "m.handtool"
    assert (
        main(["train", "--model", "linear", "--data", str(path), "-o", str(out)]) == 0
    )
    capsys.readouterr()
    text = path.read_text().splitlines()
    missing = tmp_path / "missing.csv"
    missing.write_text("\n".join(line.rsplit(",", 5)[0] for line in text) + "\n")
    with pytest.raises(ValueError, match=r"lacks the column\(s\) \['jaw'\]"):
        Dataset.from_csv(missing)
    extra = tmp_path / "extra.csv"
    extra.write_text(
        "\n".join(f"{line},{'note' if i == 0 else 1}" for i, line in enumerate(text))
    )
    with pytest.raises(ValueError, match=r"column\(s\) \['note'\]"):
        Dataset.from_csv(extra)
    assert main(["train", "--data", str(missing)]) == 1
    err = _flat_err(capsys)
    assert f"--data '{missing}'" in err and "'jaw'" in err


# ------------------------------------------- files: refuse, leave nothing
def test_align_names_its_flags_and_refuses_to_overwrite(tmp_path, capsys):
    session = write_session(tmp_path / "s.mcap", make_streams(2.0))
    out = tmp_path / "d.npz"
    assert main(["align", str(session), "-o", str(out)]) == 1
    err = _flat_err(capsys)
    assert "--jaw jaw.json" in err and "jaw_calibration=" not in err
    assert not out.exists()
    out.write_bytes(b"keep")
    assert main(["align", str(session), "-o", str(tmp_path / "d")]) == 1
    assert "--overwrite" in _flat_err(capsys) and out.read_bytes() == b"keep"


def test_align_names_the_session_without_a_jaw_calibration(tmp_path, capsys):
    from handtool.calibration import fit_jaw_calibration

    jaw = fit_jaw_calibration([-20_000, 0, 20_000], [0.0, 15.0, 30.0])
    first = write_session(
        tmp_path / "a.mcap", make_streams(2.0), calibrations={"jaw": jaw}
    )
    second = write_session(tmp_path / "b.mcap", make_streams(2.0))
    out = tmp_path / "d.npz"
    assert main(["align", str(first), str(second), "-o", str(out)]) == 1
    err = _flat_err(capsys)
    assert f"'{second}' holds no jaw calibration" in err and "--jaw" in err
    assert str(first) not in err and not out.exists()


def test_demo_refuses_a_folder_in_use_before_any_work(tmp_path, capsys):
    out = tmp_path / "demo"
    out.mkdir()
    (out / "report.md").write_text("keep")
    assert main(["demo", "--quick", "-o", str(out)]) == 1
    err = _flat_err(capsys)
    assert "--overwrite" in err and f"-o '{out}'" in err
    assert sorted(p.name for p in out.iterdir()) == ["report.md"]
    assert (out / "report.md").read_text() == "keep"


@pytest.mark.parametrize(
    ("argv", "flag", "keyword"),
    [
        (["align", "missing.mcap", "--rate", "0", "-o", "d"], "--rate 0.0", "rate="),
        (
            ["calibrate", "pose", "--simulate", "--max-spread", "-1", "-o", "p.json"],
            "--max-spread -1.0",
            "max_spread_deg",
        ),
        (
            [
                *("teleop", "m.handtool", "--simulate"),
                *("--low", "10,0,0,0", "--high", "0,90,90,30"),
            ],
            "--low 10,0,0,0 exceeds --high",
            "low=",
        ),
    ],
)
def test_errors_name_the_flags_not_python_keywords(
    argv, flag, keyword, tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 1
    err = _flat_err(capsys)
    assert flag in err and keyword not in err
    assert list(tmp_path.iterdir()) == []  # refused before any work


def test_record_refuses_first_and_a_failed_record_leaves_no_file(tmp_path, capsys):
    out = tmp_path / "s.mcap"
    argv = ["record", "--board", f"imu-board://{tmp_path / 'nosuch'}", "-o", str(out)]
    assert main([*argv, "--duration", "1"]) == 1
    capsys.readouterr()
    assert not out.exists()  # the retry is not blocked
    out.write_bytes(b"keep")
    assert main([*argv, "--duration", "1"]) == 1
    err = _flat_err(capsys)
    assert "--overwrite" in err and "overwrite=True" not in err
    assert out.read_bytes() == b"keep"


def test_every_writing_command_refuses_to_overwrite(tmp_path, capsys):
    rng = np.random.default_rng(0)
    model = save_model(
        make_study_pipeline("linear").fit(
            rng.normal(size=(40, 15)), rng.normal(size=(40, 4))
        ),
        tmp_path / "m.handtool",
    )
    existing = tmp_path / "x.json"
    existing.write_text("keep")
    roms = tmp_path / "roms"
    roms.mkdir()
    (roms / "tool.rom").write_text("keep")
    report = tmp_path / "report"
    report.mkdir()
    (report / "report.md").write_text("keep")
    sim = ["--sim-sessions", "2", "--sim-seconds", "2"]
    for argv, flag in (
        (["train", "--model", "linear", *sim, "-o", str(existing)], "-o"),
        (["evaluate", str(model), *sim, "--json", str(existing)], "--json"),
        (["sweep", *sim, "-o", str(existing)], "-o"),
        (["calibrate", "jaw", "--simulate", "-o", str(existing)], "-o"),
        (["calibrate", "pose", "--simulate", "-o", str(existing)], "-o"),
        (["emulate", "polaris", "--write-roms", str(roms)], "--write-roms"),
        (["reproduce", "--quick", "-o", str(report)], "-o"),
    ):
        assert main(argv) == 1, argv
        err = _flat_err(capsys)
        assert f"{flag} " in err and "--overwrite" in err, (argv, err)
        assert "simulating" not in err, argv  # refused before any work
    assert existing.read_text() == "keep" and (roms / "tool.rom").read_text() == "keep"
    assert (report / "report.md").read_text() == "keep"


# ------------------------------------------------------------ progress
def test_progress_is_a_line_every_few_seconds_in_a_log():
    out = io.StringIO()
    bar = LineProgress(total=10, desc="sweep", unit="fit", interval=0.05, file=out)
    bar.set_postfix_str("dfnn l=2")
    bar.update(5)
    deadline = __import__("time").monotonic() + 30
    while "left" not in out.getvalue() and __import__("time").monotonic() < deadline:
        __import__("threading").Event().wait(0.01)
    bar.update(5)
    bar.close()
    lines = out.getvalue().splitlines()
    assert any(
        "sweep: 5/10 fit in" in line and "(dfnn l=2), about" in line and "left" in line
        for line in lines
    ), lines
    assert lines[-1].startswith("sweep: 10/10 fit") and lines[-1].endswith("done")


def test_progress_picks_a_bar_or_lines(monkeypatch):
    monkeypatch.delenv("HANDTOOL_PROGRESS")
    bar = progress(total=3, desc="x")  # stderr is captured: not a terminal
    assert isinstance(bar, LineProgress)
    bar.close()
    monkeypatch.setenv("HANDTOOL_PROGRESS", "1")
    bar = progress(total=3, desc="x")
    assert not isinstance(bar, LineProgress)
    bar.close()


def test_fit_progress_sees_every_epoch_and_train_reports_them(capsys, monkeypatch):
    rng = np.random.default_rng(0)
    X, y = rng.normal(size=(40, 3)), rng.normal(size=40)
    seen = []
    with fit_progress(
        lambda est, epoch, total, loss: seen.append((type(est).__name__, epoch, total))
    ):
        DFNNRegressor(max_epochs=2).fit(X, y)
        LSTMRegressor(sequence_length=10, burn_in=2, n_units=3, max_epochs=2).fit(X, y)
    assert seen == [
        ("DFNNRegressor", 1, 2),
        ("DFNNRegressor", 2, 2),
        ("LSTMRegressor", 1, 2),
        ("LSTMRegressor", 2, 2),
    ]
    DFNNRegressor(max_epochs=1).fit(X, y)  # outside the block: not seen
    assert len(seen) == 4
    monkeypatch.delenv("HANDTOOL_PROGRESS")  # a pipe: lines
    argv = [
        "train",
        "--epochs",
        "2",
        "--units",
        "3",
        "--sim-sessions",
        "2",
        "--sim-seconds",
        "2",
        "-o",
        str(
            __import__("pathlib").Path(__import__("tempfile").mkdtemp()) / "m.handtool"
        ),
    ]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "training dfnn: 2/2 epoch in" in err and "epoch 2/2, loss" in err
