"""The model file: save_model / load_model, the allow-list, the card, the CLI's use."""

from __future__ import annotations

import io
import json
import os
import pickle
import warnings
import zipfile

import joblib
import numpy as np
import pytest
import skops.io as sio
from sklearn.linear_model import Ridge
from sklearn.model_selection import GridSearchCV, GroupKFold
from sklearn.preprocessing import FunctionTransformer

import handtool
from handtool.cli import main
from handtool.estimators import (
    DFNNRegressor,
    LSTMRegressor,
    UntrustedModelError,
    load_model,
    make_study_pipeline,
    read_model_card,
    save_model,
)
from handtool.streaming import make_glove_stepper, make_stepper

MARKER_ENV = "HANDTOOL_TEST_MARKER"


class _Payload:
    """Unpickling (or building) this creates a marker file: proof that code ran."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))

    def __setstate__(self, state):  # what skops would call, were it trusted
        open(state["marker"], "w").close()


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(120, 15))
    y = np.c_[20 * X[:, 0], 5 * X[:, 1], 30 * np.tanh(X[:, 2]), 15 + 5 * X[:, 3]]
    return X, y, np.repeat([0, 1, 2], 40)


@pytest.fixture(autouse=True)
def _quiet(monkeypatch):
    monkeypatch.setenv("HANDTOOL_PROGRESS", "0")


def _fit(name, data, **kw):
    X, y, g = data
    if name in ("dfnn", "lstm"):
        kw.setdefault("max_epochs", 1)
    if name == "lstm":
        kw.update(sequence_length=10, burn_in=2, n_units=4)
    model = make_study_pipeline(name, random_state=0, **kw)
    if name == "lstm":
        return model.fit(X, y, model__groups=g)
    return model.fit(X, y)


@pytest.mark.parametrize("name", ["dfnn", "lstm", "tree", "svr", "linear", "mlp"])
def test_every_study_model_round_trips(name, data, tmp_path):
    X, _, g = data
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the MLP's convergence warning
        model = _fit(name, data, **({"max_iter": 5} if name == "mlp" else {}))
    path = save_model(model, tmp_path / "m.handtool", notes="n")
    loaded = load_model(path)
    kw = {"groups": g} if name == "lstm" else {}
    np.testing.assert_array_equal(loaded.predict(X, **kw), model.predict(X, **kw))
    row = make_stepper(loaded).step(X[0])
    np.testing.assert_allclose(row, model.predict(X[:1])[0], atol=1e-9)


def test_bare_networks_and_a_search_round_trip(data, tmp_path):
    X, y, g = data
    for est in (
        DFNNRegressor(max_epochs=1, random_state=0),
        LSTMRegressor(sequence_length=10, burn_in=2, n_units=3, max_epochs=1),
    ):
        est.fit(X, y)
        path = save_model(est, tmp_path / f"{type(est).__name__}.handtool")
        np.testing.assert_array_equal(load_model(path).predict(X), est.predict(X))
    search = GridSearchCV(Ridge(), {"alpha": [0.1, 10.0]}, cv=GroupKFold(2))
    search.fit(X, y, groups=g)
    path = save_model(search, tmp_path / "search.handtool")
    loaded = load_model(path)
    assert isinstance(loaded, Ridge) and loaded.alpha == search.best_params_["alpha"]
    unrefit = GridSearchCV(Ridge(), {"alpha": [1.0]}, cv=2, refit=False).fit(X, y)
    with pytest.raises(ValueError, match="refit=False"):
        save_model(unrefit, tmp_path / "x.handtool")
    with pytest.raises(ValueError, match="not fitted"):
        save_model(Ridge(), tmp_path / "x.handtool")


def test_top_level_names_and_the_card(data, tmp_path):
    X, y, _ = data
    model = Ridge().fit(X, y)
    path = handtool.save_model(
        model,
        tmp_path / "r.handtool",
        target_names=["roll", "pitch", "yaw", "jaw"],
        target_units=["deg"] * 4,
        train_sessions=["a", "b"],
        scores={"r2": np.array([0.5, 0.6, 0.7, 0.8])},
        notes="free text",
        representation="joint_angles",
    )
    assert handtool.load_model is load_model
    card = handtool.read_model_card(path)
    assert card["scores"]["r2"] == [0.5, 0.6, 0.7, 0.8]  # numpy made plain
    assert card["notes"] == "free text" and card["train_sessions"] == ["a", "b"]
    assert set(card["versions"]) >= {"handtool", "scikit-learn", "torch", "numpy"}
    assert card["format_version"] == 1 and card["created"].endswith("+00:00")
    assert card["n_features_in"] == 15 and card["model_class"] == "Ridge"
    with pytest.raises(FileExistsError, match="overwrite=True"):
        save_model(model, path)
    save_model(model, path, overwrite=True, notes="again")
    assert read_model_card(path)["notes"] == "again"
    with pytest.raises(TypeError, match="not plain data"):
        save_model(model, tmp_path / "bad.handtool", notes=object())
    assert not (tmp_path / "bad.handtool").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["r.handtool"]  # no partial file


def _pickles(tmp_path):
    """A pickle and a joblib file whose loading would create a marker file."""
    marker = tmp_path / "marker"
    payload = _Payload(str(marker))
    raw = tmp_path / "evil.pkl"
    raw.write_bytes(pickle.dumps(payload))
    job = tmp_path / "evil.joblib"
    joblib.dump({"format": "handtool.model/1", "meta": {}, "model": payload}, job)
    return marker, (raw, job)


def test_a_pickle_runs_nothing_in_any_loader(tmp_path, capsys):
    marker, files = _pickles(tmp_path)
    for path in files:
        with pytest.raises(ValueError, match="trusted=True"):
            load_model(path)
        with pytest.raises(ValueError, match="not a handtool model file"):
            read_model_card(path)
        for argv in (
            ["evaluate", str(path), "--sim-sessions", "1", "--sim-seconds", "2"],
            ["teleop", str(path), "--simulate", "--max-frames", "1"],
            ["model", "show", str(path)],
            ["model", "convert", str(path), str(tmp_path / "new.handtool")],
        ):
            assert main(argv) == 1
            err = " ".join(capsys.readouterr().err.split())
            assert "not a handtool model file" in err, err
            assert "--trust-pickle" in err and "trusted=True" not in err, err
    assert not marker.exists()
    # the same payload inside a model file's skops part is refused by type
    path = tmp_path / "evil.handtool"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr(
            "card.json",
            json.dumps({"format": "handtool.model", "format_version": 1, "card": {}}),
        )
        zf.writestr("model.skops", sio.dumps(_Payload(str(marker))))
    with pytest.raises(UntrustedModelError, match=r"test_model_file\._Payload") as err:
        load_model(path)
    assert "trusted=[" in str(err.value)
    assert main(["teleop", str(path), "--simulate", "--max-frames", "1"]) == 1
    flat = " ".join(capsys.readouterr().err.split())
    assert (
        "--trust-type tests.test_model_file._Payload" in flat
        or "--trust-type test_model_file._Payload" in flat
    ), flat
    assert not marker.exists()


def test_a_function_outside_the_allow_list_is_refused(tmp_path, data):
    X, _, _ = data
    model = FunctionTransformer(func=os.getcwd).fit(X)
    path = save_model(model, tmp_path / "f.handtool")
    with pytest.raises(UntrustedModelError, match="getcwd") as err:
        load_model(path)
    assert err.value.types and "getcwd" in err.value.types[0]
    assert load_model(path, trusted=err.value.types).func is os.getcwd


def _with_schema(tmp_path, name, schema, arrays=()):
    """A model file whose skops part holds a hand-written schema (a crafted file)."""
    inner = tmp_path / f"{name}.skops"
    with zipfile.ZipFile(inner, "w") as zf:
        zf.writestr(
            "schema.json",
            json.dumps(
                {**schema, "protocol": sio._protocol.PROTOCOL, "_skops_version": "0.10"}
            ),
        )
        for key, array in arrays:
            with zf.open(key, "w") as f:
                np.save(f, array, allow_pickle=False)
    path = tmp_path / f"{name}.handtool"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr(
            "card.json",
            json.dumps({"format": "handtool.model", "format_version": 1, "card": {}}),
        )
        zf.writestr("model.skops", inner.read_bytes())
    return path


def _json(value):
    return {
        "__class__": type(value).__name__,
        "__module__": "builtins",
        "__loader__": "JsonNode",
        "content": json.dumps(value),
        "is_json": True,
    }


def test_a_function_of_a_trusted_package_is_not_called(tmp_path, capsys):
    # skops calls the type a ConstructorFromReduceNode names: trusting all of
    # scikit-learn by package would let this file run a Python script
    marker = tmp_path / "marker"
    script = f"import pathlib; pathlib.Path({str(marker)!r}).touch()"
    path = _with_schema(
        tmp_path,
        "call",
        {
            "__class__": "assert_run_python_script_without_output",
            "__module__": "sklearn.utils._testing",
            "__loader__": "ConstructorFromReduceNode",
            "content": {
                "__class__": "tuple",
                "__module__": "builtins",
                "__loader__": "TupleNode",
                "content": [_json(script)],
            },
        },
    )
    with pytest.raises(UntrustedModelError, match="assert_run_python_script"):
        load_model(path)
    assert main(["teleop", str(path), "--simulate", "--max-frames", "1"]) == 1
    assert "--trust-type sklearn.utils._testing." in " ".join(
        capsys.readouterr().err.split()
    )
    assert not marker.exists()


def test_a_malformed_decision_tree_is_refused_on_load(tmp_path, data):
    from sklearn.tree import DecisionTreeRegressor

    X, y, _ = data
    tree = DecisionTreeRegressor(max_depth=3, random_state=0).fit(X, y)
    path = save_model(tree, tmp_path / "tree.handtool")
    np.testing.assert_array_equal(load_model(path).predict(X), tree.predict(X))
    # the same file with one child index pointing far outside the node array
    with zipfile.ZipFile(path) as zf:
        card, blob = zf.read("card.json"), zf.read("model.skops")
    bad = tmp_path / "bad.handtool"
    with zipfile.ZipFile(io.BytesIO(blob)) as inner, zipfile.ZipFile(bad, "w") as out:
        out.writestr("card.json", card)
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w") as rebuilt:
            for member in inner.namelist():
                content = inner.read(member)
                if member.endswith(".npy"):
                    array = np.load(io.BytesIO(content), allow_pickle=False)
                    if array.dtype.names and "left_child" in array.dtype.names:
                        array = array.copy()
                        array["left_child"][0] = 10**6
                        f = io.BytesIO()
                        np.save(f, array, allow_pickle=False)
                        content = f.getvalue()
                rebuilt.writestr(member, content)
        out.writestr("model.skops", buf.getvalue())
    with pytest.raises(ValueError, match="malformed decision tree: a child index"):
        load_model(bad)


def test_old_pickles_load_when_trusted_with_a_warning(tmp_path, data, capsys):
    X, y, _ = data
    model = Ridge().fit(X, y)
    old = tmp_path / "old.joblib"
    joblib.dump(
        {
            "format": "handtool.model/1",
            "meta": {"input": "joint_angles"},
            "model": model,
        },
        old,
    )
    with pytest.warns(UserWarning, match="can run any code"):
        loaded = load_model(old, trusted=True)
    np.testing.assert_array_equal(loaded.predict(X), model.predict(X))
    new = tmp_path / "new.handtool"
    assert main(["model", "convert", str(old), str(new), "--trust-pickle"]) == 0
    assert "WARNING" in capsys.readouterr().err
    assert read_model_card(new)["representation"] == "joint_angles"
    np.testing.assert_array_equal(load_model(new).predict(X), model.predict(X))


def test_a_file_from_a_newer_handtool_says_so(tmp_path, data):
    X, y, _ = data
    path = save_model(Ridge().fit(X, y), tmp_path / "r.handtool")
    with zipfile.ZipFile(path) as zf:
        manifest = json.loads(zf.read("card.json"))
        blob = zf.read("model.skops")
    manifest["format_version"] = 99
    manifest["card"]["versions"]["handtool"] = "9.0"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("card.json", json.dumps(manifest))
        zf.writestr("model.skops", blob)
    for call in (load_model, read_model_card):
        with pytest.raises(
            ValueError, match=r"format version 99.*handtool 9\.0.*Upgrade"
        ):
            call(path)


def test_a_gpu_trained_network_loads_on_the_cpu(tmp_path, data):
    """By construction: the saved device is one this machine lacks."""
    X, y, _ = data
    net = DFNNRegressor(max_epochs=1, random_state=0).fit(X, y)
    expected = net.predict(X)
    net.device = "cuda:0"  # as if trained there (the weights are saved as arrays)
    path = save_model(net, tmp_path / "gpu.handtool")
    if not __import__("torch").cuda.is_available():
        with pytest.warns(UserWarning, match="loaded on the CPU"):
            loaded = load_model(path)
        assert loaded.device == "cpu" and loaded.net_.device == "cpu"
        np.testing.assert_array_equal(loaded.predict(X), expected)
    # a pickle of a fitted network holds arrays, not a skorch net
    state = net.__getstate__()
    assert "net_" not in state and all(
        isinstance(v, np.ndarray) for v in state["_weights_"].values()
    )


def test_search_best_estimator_runs_in_teleop_simulate(tmp_path, data, capsys):
    X, y, g = data
    search = GridSearchCV(
        make_study_pipeline("linear"),
        {"regressor__model__fit_intercept": [True, False]},
        cv=GroupKFold(3),
    ).fit(X, y, groups=g)
    path = save_model(search.best_estimator_, tmp_path / "best.handtool")
    card = read_model_card(path)
    assert card["representation"] == "joint_angles" and card["hand_model"]
    argv = ["teleop", str(path), "--simulate", "--sink", "stdout", "--max-frames", "5"]
    assert main(argv) == 0
    lines = capsys.readouterr().out.splitlines()
    sim = ["--sim-sessions", "1", "--sim-seconds", "2"]
    assert main(["evaluate", str(path), *sim]) == 0  # and in evaluate
    assert "r2" in capsys.readouterr().out
    assert len(lines) >= 3 and {"roll", "jaw"} <= set(json.loads(lines[-1]))


def test_train_writes_a_model_python_loads_and_steps(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "m.handtool"
    sim = ["--sim-sessions", "3", "--sim-seconds", "3"]
    argv = ["train", "--model", "linear", "--test-sessions", "1", *sim, "-o", str(out)]
    assert main([*argv, "--notes", "first"]) == 0
    capsys.readouterr()
    model = load_model(out)
    card = read_model_card(out)
    assert card["representation"] == "joint_angles" and len(card["feature_names"]) == 15
    assert card["target_units"] == ["deg"] * 4 and len(card["train_sessions"]) == 2
    assert len(card["held_out_scores"]["r2"]) == 4 and card["notes"] == "first"
    assert len(card["held_out_scores"]["sessions"]) == 1
    frame = np.tile([1.0, 0.0, 0.0, 0.0], 12)
    assert make_glove_stepper(model).step(frame).shape == (4,)
    assert make_stepper(model).step(np.zeros(15)).shape == (4,)
    # an existing output is refused before any work, with the flag to use
    assert main(argv) == 1
    err = " ".join(capsys.readouterr().err.split())
    assert "--overwrite" in err and "training" not in err
    assert main([*argv, "--overwrite"]) == 0
    capsys.readouterr()
    # model show prints the card
    assert main(["model", "show", str(out)]) == 0
    shown = capsys.readouterr().out
    assert "held-out scores" in shown and "roll (deg)" in shown, shown
    assert main(["model", "show", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["estimator"] == "linear"
    assert list(tmp_path.iterdir()) == [out]  # nothing else written


def test_evaluate_warns_on_the_training_sessions(tmp_path, capsys):
    out = tmp_path / "m.handtool"
    sim = ["--sim-sessions", "2", "--sim-seconds", "3"]
    assert (
        main(["train", "--model", "linear", *sim, "--seed", "4", "-o", str(out)]) == 0
    )
    capsys.readouterr()
    assert main(["evaluate", str(out), *sim, "--seed", "4"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "WARNING: the data include 2 of the model's training sessions" in text
    assert main(["evaluate", str(out), *sim, "--seed", "5"]) == 0
    assert "WARNING" not in capsys.readouterr().out


def test_teleop_writes_only_what_is_asked(tmp_path, capsys, monkeypatch, data):
    X, y, _ = data
    monkeypatch.chdir(tmp_path)
    path = save_model(make_study_pipeline("linear").fit(X, y), tmp_path / "m.handtool")
    base = ["teleop", str(path), "--simulate", "--max-frames", "3"]
    assert main([*base, "--sink", "stdout"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "m.handtool"
    ]  # no teleop.json
    log, cmds = tmp_path / "log.json", tmp_path / "c.mcap"
    for existing, argv in (
        (log, [*base, "--sink", "stdout", "--log", str(log)]),
        (cmds, [*base, "--sink", "mcap", "--out", str(cmds)]),
    ):
        existing.write_bytes(b"keep")
        capsys.readouterr()
        assert main(argv) == 1
        assert "--overwrite" in capsys.readouterr().err
        assert existing.read_bytes() == b"keep"
        assert main([*argv, "--overwrite"]) == 0
        assert existing.read_bytes() != b"keep"
    assert main([*base, "--sink", "mcap"]) == 1
    assert "--out FILE" in capsys.readouterr().err


def test_teleop_that_fails_midway_leaves_no_partial_output(tmp_path, capsys, data):
    import socket

    X, y, _ = data
    path = save_model(make_study_pipeline("linear").fit(X, y), tmp_path / "m.handtool")
    out = tmp_path / "out"
    out.mkdir()
    # the live view's port is taken: teleop fails after its sink file was opened
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    with taken:
        argv = ["teleop", str(path), "--simulate", "--max-frames", "3"]
        argv += ["--sink", "mcap", "--out", str(out / "c.mcap")]
        argv += ["--log", str(out / "log.json"), "--live", str(taken.getsockname()[1])]
        assert main(argv) == 1
    assert "--live" in capsys.readouterr().err
    assert list(out.iterdir()) == []  # neither file, nor a temporary one
