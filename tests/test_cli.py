"""The handtool command: help, errors, and each command on the emulators."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from handtool.cli import build_parser, main


def _commands():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    return sorted(sub.choices)


ALL = [
    "align",
    "calibrate",
    "demo",
    "devices",
    "emulate",
    "evaluate",
    "import",
    "model",
    "record",
    "recording",
    "reproduce",
    "sweep",
    "teleop",
    "train",
    "view",
]


@pytest.fixture(autouse=True)
def _quiet(monkeypatch):
    monkeypatch.setenv("HANDTOOL_PROGRESS", "0")


def test_every_command_is_there_and_has_help_with_an_example(capsys):
    assert _commands() == ALL
    for argv in [[c] for c in ALL] + [
        ["calibrate", "jaw"],
        ["calibrate", "pose"],
        ["recording", "check"],
        ["recording", "recover"],
        ["model", "show"],
        ["model", "convert"],
    ]:
        with pytest.raises(SystemExit) as exit_:
            main([*argv, "--help"])
        assert exit_.value.code == 0
        out = capsys.readouterr().out
        assert "example:" in out and "handtool " + argv[0] in out, argv


def test_no_command_prints_help_and_fails(capsys):
    assert main([]) == 2
    assert "demo" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (
            ["train", "--data", "missing.npz"],
            ["--data 'missing.npz'", "handtool align"],
        ),
        (["teleop", "none.joblib", "--simulate"], ["none.joblib", "handtool train"]),
        (
            ["calibrate", "jaw", "--simulate", "--angles", "5", "-o", "x.json"],
            ["--angles '5'", "at least two"],
        ),
        (["record", "--duration", "5", "-o", "x.mcap"], ["--board URL", "--simulate"]),
        (["devices", "--probe", "nosuch:///dev/x"], ["nosuch"]),
        (["demo", "--board", "imu-board:///dev/null"], ["--tracker"]),
    ],
)
def test_errors_are_one_readable_paragraph(argv, words, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 1
    err = " ".join(capsys.readouterr().err.split())
    assert "Traceback" not in err and "--debug" in err
    for word in words:
        assert word in err, (word, err)


def _fails_in_one_paragraph(argv, capsys, *words):
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and "--debug" in err, err
    flat = " ".join(err.split())
    for word in words:
        assert word in flat, (word, flat)
    return flat


SIM = ["--sim-sessions", "2", "--sim-seconds", "2"]


def test_bad_model_parameters_list_the_valid_ones(capsys):
    _fails_in_one_paragraph(
        ["train", "--param", "bogus=1", *SIM],
        capsys,
        "['bogus'] is not a parameter of DFNNRegressor",
        "'n_units'",
    )
    flat = _fails_in_one_paragraph(
        ["train", "--model", "svr", "--layers", "2", *SIM],
        capsys,
        "--layers is for the networks",
        "--param KEY=VALUE",
    )
    assert "simulating" not in flat  # refused before any data are made
    _fails_in_one_paragraph(
        ["train", "--model", "svr", "--param", "n_layers=2", *SIM],
        capsys,
        "of SVR (estimator 'svr')",
        "'epsilon'",
    )
    _fails_in_one_paragraph(
        ["train", "--model", "forest", *SIM], capsys, "--model 'forest' is not"
    )
    flat = _fails_in_one_paragraph(
        ["train", "--param", "dropout=1.5", *SIM],
        capsys,
        "a model parameter (--param",
        "'dropout' parameter of DFNNRegressor",
    )
    assert "simulating" not in flat and "training" not in flat  # before any work


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["train", "--test-sessions", "-1"], ["--test-sessions -1 must be >= 0"]),
        (["train", "--epochs", "0"], ["--epochs 0 must be >= 1"]),
        (["train", "--sim-sessions", "0"], ["--sim-sessions 0 must be >= 1"]),
        (["train", "--lr", "-0.1"], ["--lr -0.1 must be > 0"]),
        (["sweep", "--cv", "1"], ["--cv 1 must be >= 2"]),
        (["sweep", "--epochs", "0"], ["--epochs 0 must be >= 1"]),
        (["sweep", "--units", "10", "0"], ["--units 0 must be >= 1"]),
        (["sweep", "--n-jobs", "0"], ["--n-jobs 0 starts no worker"]),
        (["reproduce", "--cv", "1"], ["--cv 1 must be >= 2"]),
        (["reproduce", "--epochs", "0"], ["--epochs 0 must be >= 1"]),
        (["reproduce", "--layers", "0"], ["--layers 0 must be >= 1"]),
        (["evaluate", "m.joblib", "--sim-seconds", "0"], ["--sim-seconds 0"]),
        (["teleop", "m.joblib", "--simulate", "--duration", "0"], ["--duration 0"]),
        (["teleop", "m.joblib", "--simulate", "--max-frames", "0"], ["--max-frames"]),
        (["teleop", "m.joblib", "--simulate", "--start", "1,2"], ["--start '1,2'"]),
        (["demo", "--sessions", "0"], ["--sessions 0"]),
        (["demo", "--sim-seconds", "0"], ["--sim-seconds 0"]),
        (
            ["calibrate", "pose", "--simulate", "--frames", "0", "-o", "p.json"],
            ["--frames 0"],
        ),
    ],
)
def test_counts_are_checked_before_any_work(argv, words, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    flat = _fails_in_one_paragraph(argv, capsys, *words)
    assert "simulating" not in flat and "training" not in flat


def test_reproduce_refuses_to_overwrite_a_figure_before_any_work(tmp_path, capsys):
    (tmp_path / "sweep.png").write_bytes(b"an earlier figure")
    flat = _fails_in_one_paragraph(
        ["reproduce", "--quick", "-o", str(tmp_path)],
        capsys,
        "sweep.png",
        "--overwrite",
    )
    assert "sweep:" not in flat and not (tmp_path / "report.md").exists()
    assert (tmp_path / "sweep.png").read_bytes() == b"an earlier figure"


def test_files_that_are_not_models_or_data_sets(tmp_path, capsys):
    text = tmp_path / "notes.txt"
    text.write_text("not a model\n")
    empty = tmp_path / "empty.joblib"
    empty.write_bytes(b"")
    arrays = tmp_path / "arrays.npz"
    np.savez(arrays, x=np.zeros(3))
    for path in (text, empty, arrays):
        for argv in (
            ["evaluate", str(path), *SIM],
            ["teleop", str(path), "--simulate", "--max-frames", "1"],
        ):
            _fails_in_one_paragraph(argv, capsys, "is not a handtool model file")
    for path in (text, empty):
        _fails_in_one_paragraph(
            ["train", "--data", str(path)], capsys, "is not a handtool data set file"
        )
    _fails_in_one_paragraph(
        ["train", "--data", str(arrays)], capsys, "is not a handtool Dataset file"
    )


def test_prompts_without_a_terminal_say_so(monkeypatch, capsys, tmp_path):
    from handtool.devices.imu_board import BoardEmulator
    from handtool.devices.polaris import PolarisEmulator

    monkeypatch.setattr(sys, "stdin", open(os.devnull))  # noqa: SIM115
    monkeypatch.chdir(tmp_path)
    board, tracker = BoardEmulator(rate_hz=200.0), PolarisEmulator()
    with board.serve_pyserial(), tracker.serve_pyserial():
        board_url = board.server.device_url("imu-board")
        for argv in (  # without a terminal they are hands-free unless told --keys
            ["calibrate", "pose", "--board", board_url, "--keys", "-o", "p.json"],
            ["calibrate", "jaw", "--board", board_url, "--keys", "-o", "j.json"],
        ):
            _fails_in_one_paragraph(
                argv, capsys, "needs an interactive terminal", "--hands-free"
            )
        demo = ["demo", "--board", board_url, "--tools", "emulated"]
        demo += ["--tracker", tracker.server.device_url("polaris"), "-o", "out"]
        _fails_in_one_paragraph(
            demo, capsys, "needs an interactive terminal", "leave out --board"
        )


def test_an_unexpected_error_is_still_one_paragraph(monkeypatch, capsys):
    from handtool.cli import _train

    def broken(args):
        raise RuntimeError("something nobody expected")

    monkeypatch.setattr(_train, "run_train", broken)
    _fails_in_one_paragraph(
        ["train"], capsys, "RuntimeError: something nobody expected", "report it"
    )
    with pytest.raises(RuntimeError):
        main(["--debug", "train"])
    monkeypatch.setattr(_train, "run_train", lambda args: input())
    monkeypatch.setattr(sys, "stdin", open(os.devnull))  # noqa: SIM115
    _fails_in_one_paragraph(["train"], capsys, "needs an interactive terminal")


def test_train_refuses_raw_quaternions_without_their_static_pose(tmp_path, capsys):
    from handtool.datasets import make_hand_tool_dataset

    raw = make_hand_tool_dataset(
        n_sessions=2,
        duration_s=2.0,
        random_state=0,
        representation="quaternions",
        calibrated=False,
    )
    del raw.meta["static_pose"]
    path = raw.save(tmp_path / "raw")
    _fails_in_one_paragraph(
        ["train", "--data", str(path), "--epochs", "1"],
        capsys,
        "no static pose for session(s)",
        "handtool align --pose",
    )


def test_debug_shows_the_traceback(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(FileNotFoundError):
        main(["--debug", "train", "--data", "missing.npz"])


def test_devices_lists_plugins_and_probes_an_emulated_board(capsys):
    from handtool.devices.imu_board import BoardEmulator

    assert main(["devices"]) == 0
    out = capsys.readouterr().out
    assert "imu-board" in out and "polaris" in out and "serial ports" in out
    emu = BoardEmulator(rate_hz=200.0)
    with emu.serve_pyserial():
        assert (
            main(
                [
                    "devices",
                    "--probe",
                    emu.server.device_url("imu-board"),
                    "--frames",
                    "3",
                ]
            )
            == 0
        )
    out = capsys.readouterr().out
    assert "plugin:   imu-board" in out and out.count("frame counter=") == 3


def _first_line(proc, timeout=20.0):
    import select

    ready, _, _ = select.select([proc.stdout], [], [], timeout)
    assert ready, "the emulator printed nothing"
    return proc.stdout.readline().strip()


def _emulate(*args):
    env = {**os.environ, "HANDTOOL_PROGRESS": "0"}
    return subprocess.Popen(
        [sys.executable, "-m", "handtool.cli", "emulate", *args, "--seconds", "10"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


def test_emulate_prints_the_address_first_and_serves_until_stopped(tmp_path):
    from handtool.devices.imu_board import IMUBoard
    from handtool.devices.polaris import Polaris

    board = _emulate("imu-board", "--pty")
    tracker = _emulate("polaris", "--tcp", "0", "--write-roms", str(tmp_path))
    try:
        path = _first_line(board)
        address = _first_line(tracker)
        assert path.startswith("/dev/")
        host, port = address.rsplit(":", 1)
        assert host == "127.0.0.1" and int(port) > 0
        with IMUBoard(f"imu-board://{path}") as dev:
            frame = dev.read(timeout=5.0)
        assert frame is not None and frame.quaternions.shape == (12, 4)
        tools = {"wrist": tmp_path / "wrist.rom", "tool": tmp_path / "tool.rom"}
        with Polaris(f"polaris+tcp://{address}", tools=tools) as dev:
            assert sorted(dev.read(timeout=5.0).tools) == ["tool", "wrist"]
    finally:
        for proc in (board, tracker):
            proc.send_signal(signal.SIGTERM)
    for proc, shown in ((board, f"imu-board://{path}"), (tracker, address)):
        assert proc.wait(timeout=10) == 0
        err = proc.stderr.read()
        assert "open it as" in err and shown in err, err  # the hint had no address


def test_calibrate_record_align_on_the_emulators(tmp_path, capsys):
    from handtool.calibration import JawCalibration, StaticPose
    from handtool.datasets import Dataset

    jaw, pose = tmp_path / "jaw.json", tmp_path / "pose.json"
    assert (
        main(["calibrate", "jaw", "--simulate", "--samples", "10", "-o", str(jaw)]) == 0
    )
    assert JawCalibration.load(jaw).angles == (0.0, 10.0, 20.0, 30.0)
    assert (
        main(["calibrate", "pose", "--simulate", "--frames", "60", "-o", str(pose)])
        == 0
    )
    assert len(StaticPose.load(pose).sensor_names) == 12
    mcap, data = tmp_path / "s.mcap", tmp_path / "data.npz"
    argv = [
        "record",
        "--simulate",
        "--duration",
        "3",
        "--notes",
        "test",
        "-o",
        str(mcap),
    ]
    assert main([*argv, "--calibration", str(jaw), "--meta", "surgeon=T"]) == 0
    assert (
        main(
            [
                "align",
                str(mcap),
                "--skip",
                "1",
                "-o",
                str(data),
                "--csv",
                str(tmp_path / "d.csv"),
            ]
        )
        == 0
    )
    ds = Dataset.load(data)
    assert ds.X.shape[1] == 15 and ds.n_sessions == 1 and len(ds) > 10
    assert np.all((ds.y[:, 3] >= 0) & (ds.y[:, 3] <= 30.5))
    assert (tmp_path / "d.csv").read_text().startswith("t,session,ff_j1")
    back = Dataset.from_csv(tmp_path / "d.csv")  # align --csv reads back
    assert back.X.shape == ds.X.shape and back.session_names == ds.session_names
    err = capsys.readouterr().err
    assert (
        "capturing the simulated surgeon's static pose" in err
    )  # the jaw came from the file


def test_train_evaluate_sweep_and_teleop(tmp_path, capsys):
    from mcap.reader import make_reader

    model = tmp_path / "m.handtool"
    config = tmp_path / "train.toml"
    config.write_text(
        f'model = "dfnn"\noutput = "{model}"\n[params]\nn_units = 6\nmax_epochs = 2\n'
    )
    sim = ["--sim-sessions", "3", "--sim-seconds", "5"]
    assert (
        main(
            [
                "train",
                "--config",
                str(config),
                "--layers",
                "1",
                "--test-sessions",
                "1",
                *sim,
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "r2 test" in out and str(model) in out
    scores = tmp_path / "scores.json"
    assert (
        main(
            [
                "evaluate",
                str(model),
                "--sim-sessions",
                "1",
                "--sim-seconds",
                "4",
                "--json",
                str(scores),
            ]
        )
        == 0
    )
    assert len(json.loads(scores.read_text())["rmse"]) == 4
    sweep = tmp_path / "sweep.json"
    argv = [
        "sweep",
        "--models",
        "dfnn",
        "--layers",
        "1",
        "--units",
        "3",
        "6",
        "--epochs",
        "1",
        "--cv",
        "2",
    ]
    assert main([*argv, *sim, "-o", str(sweep)]) == 0
    grid = json.loads(sweep.read_text())["dfnn"]
    assert grid["units"] == [3, 6] and np.asarray(grid["nmse"]).shape == (1, 2)

    commands, log = tmp_path / "c.mcap", tmp_path / "teleop.json"
    argv = [
        "teleop",
        str(model),
        "--simulate",
        "--sink",
        "mcap",
        "--out",
        str(commands),
    ]
    assert (
        main(
            [*argv, "--max-frames", "40", "--high", "180,90,180,20", "--log", str(log)]
        )
        == 0
    )
    stats = json.loads(log.read_text())
    assert stats["frames"] == 40 and stats["commands"] >= 30
    with open(commands, "rb") as fh:
        sent = [
            json.loads(m.data)
            for _, _, m in make_reader(fh).iter_messages(topics=["/teleop/command"])
        ]
    assert len(sent) == stats["commands"]
    assert all(0.0 <= c["jaw"] <= 20.0 for c in sent)  # the instrument's limit holds
    assert "first" in sent[0]["flags"]  # the instrument's pose was not given
    # with --start the commands ramp from the instrument's pose instead
    assert (
        main(
            [
                *argv,
                "--max-frames",
                "5",
                "--start",
                "0,0,0,0",
                "--max-rate",
                "1,1,1,1",
                "--overwrite",
                "--live",  # and shown on a live view (any free port)
                "0",
            ]
        )
        == 0
    )
    with open(commands, "rb") as fh:
        ramp = [json.loads(m.data) for _, _, m in make_reader(fh).iter_messages()]
    assert all(abs(c["jaw"]) <= 0.5 for c in ramp)
    assert not any("first" in c["flags"] for c in ramp)


def test_teleop_engage_key_needs_a_terminal(tmp_path, monkeypatch):
    from handtool.cli._common import save_model
    from handtool.estimators import make_study_pipeline

    rng = np.random.default_rng(0)
    model = make_study_pipeline("linear").fit(
        rng.normal(size=(50, 15)), rng.normal(size=(50, 4))
    )
    path = save_model(model, tmp_path / "lin.handtool", {})
    monkeypatch.setattr(sys, "stdin", open(os.devnull))  # noqa: SIM115
    assert (
        main(
            ["teleop", str(path), "--simulate", "--engage", "key", "--max-frames", "5"]
        )
        == 1
    )


def test_demo_quick_end_to_end(tmp_path, capsys):
    argv = [
        "demo",
        "--quick",
        "--sessions",
        "2",
        "--seconds",
        "3",
        "--sim-sessions",
        "2",
    ]
    assert main([*argv, "--sim-seconds", "8", "-o", str(tmp_path)]) == 0
    out = capsys.readouterr()
    assert "Table 1: held-out recorded session(s) rec2-surgeonB" in out.out
    for model in ("DFNN", "LSTM", "tree", "SVR", "linear", "sklearn MLP"):
        assert model in out.out
    assert "recorded** (rec1-surgeonA, rec2-surgeonB)" in out.out
    assert "[6/6]" in out.err and "drops" in out.err
    report = (tmp_path / "report.md").read_text()
    assert "Where the data came from" in report and "## 6." in report
    assert (tmp_path / "sweep.png").exists() and (tmp_path / "dfnn.handtool").exists()
    assert len(list((tmp_path / "recordings").glob("*.mcap"))) == 2


def test_reproduce_quick_on_a_data_file(tmp_path, capsys):
    from handtool.datasets import make_hand_tool_dataset

    path = make_hand_tool_dataset(n_sessions=3, duration_s=8.0, random_state=2).save(
        tmp_path / "d"
    )
    argv = [
        "reproduce",
        "--quick",
        "--data",
        str(path),
        "--layers",
        "1",
        "--units",
        "4",
        "--epochs",
        "1",
    ]
    assert main([*argv, "--no-figures", "-o", str(tmp_path / "rep")]) == 0
    assert "sklearn MLP" in capsys.readouterr().out
    text = (tmp_path / "rep" / "report.md").read_text()
    assert (
        "## 2. Table 1" in text and "handtool.datasets.make_hand_tool_dataset" in text
    )


def test_train_init_fine_tunes_a_saved_model_and_says_from_which(tmp_path, capsys):
    import hashlib

    from handtool import load_model, read_model_card
    from handtool.datasets import make_hand_tool_dataset

    base = tmp_path / "base.handtool"
    sim = ["--sim-sessions", "2", "--sim-seconds", "4"]
    argv = ["train", "--units", "4", "--epochs", "2", *sim, "-o", str(base)]
    assert main(argv) == 0
    new = make_hand_tool_dataset(
        n_sessions=1, duration_s=4.0, n_surgeons=1, random_state=9
    ).save(tmp_path / "new")
    tuned = tmp_path / "tuned.handtool"
    argv = ["train", "--init", str(base), "--data", str(new), "--epochs", "3"]
    assert main([*argv, "-o", str(tuned)]) == 0
    card = read_model_card(tuned)
    source = card["fine_tuned_from"]
    assert source["file"] == str(base) and source["estimator"] == "dfnn"
    assert source["sha256"] == hashlib.sha256(base.read_bytes()).hexdigest()
    assert card["train_sessions"] != source["train_sessions"]
    assert card["params"]["max_epochs"] == 3 and card["params"]["early_stopping"]
    before, after = (load_model(p) for p in (base, tuned))
    net = after.regressor_.named_steps["model"]
    assert net.n_epochs_ > 2 and not net.warm_start  # trained on, from the base's 2
    # The scalers are the base model's: the inputs keep their meaning.
    np.testing.assert_array_equal(after.regressor_[0].mean_, before.regressor_[0].mean_)
    capsys.readouterr()
    _fails_in_one_paragraph(
        ["train", "--init", str(base), "--layers", "3", *sim],
        capsys,
        "--layers does not go with --init",
    )
