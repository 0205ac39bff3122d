"""Every example runs in its simulated mode (small sizes, so the suite stays fast)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

RUNS = {
    "record_session": (["--simulate", "--seconds", "2"], ["polaris tool", "complete"]),
    "calibrate_jaw": (
        ["--simulate", "--samples", "8"],
        ["largest error against the simulated gauge: 0.0"],
    ),
    "compare_models": (
        ["--simulate", "--sessions", "3", "--seconds", "6", "--epochs", "1"],
        ["DFNNRegressor n=20", "DecisionTreeRegressor", "Ridge", "best:"],
    ),
    "sweep_on_dask": (
        [
            "--simulate",
            "--layers",
            "1",
            "2",
            "--units",
            "4",
            "--epochs",
            "1",
            "--sessions",
            "3",
            "--seconds",
            "6",
        ],
        ["Client", "DFNN mean RMSE", "best: l="],
    ),
    "teleoperate": (
        ["--simulate", "--seconds", "1.5", "--epochs", "2"],
        ["robot:", "latency p50"],
    ),
}


def _load(name: str):
    spec = importlib.util.spec_from_file_location(
        f"example_{name}", EXAMPLES / f"{name}.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_example_is_run_here():
    scripts = {p.stem for p in EXAMPLES.glob("*.py") if not p.stem.startswith("_")}
    assert scripts == set(RUNS)
    for name in scripts:
        text = (EXAMPLES / f"{name}.py").read_text()
        assert "--simulate" in text.split('"""')[1], (
            f"{name}'s docstring shows --simulate"
        )


@pytest.fixture
def two_torch_threads():
    """The caller's torch setting, which an example run in process must leave alone."""
    torch = pytest.importorskip("torch")
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    yield torch
    torch.set_num_threads(before)


@pytest.mark.parametrize("name", sorted(RUNS))
def test_example_runs_simulated(name, monkeypatch, capsys, tmp_path, two_torch_threads):
    argv, expected = RUNS[name]
    monkeypatch.syspath_prepend(str(EXAMPLES))
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", [f"{name}.py", *argv])
    assert _load(name).main(argv) == 0
    assert two_torch_threads.get_num_threads() == 2, f"{name} changed torch's threads"
    out = capsys.readouterr().out
    for text in expected:
        assert text in out, (name, text, out[-2000:])


def test_examples_refuse_to_guess_without_devices(monkeypatch, capsys):
    monkeypatch.syspath_prepend(str(EXAMPLES))
    for name in RUNS:
        with pytest.raises(SystemExit) as exit_:
            _load(name).main([])
        assert exit_.value.code == 2
        assert "--simulate" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.timeout(900)  # four CLI runs with training: minutes on a loaded machine
def test_workflow_recipe_runs_on_the_emulated_rig(tmp_path):
    """examples/workflow.sh, the recipe of docs/guide/workflow.md, as written.

    Real time: the calibrations and the recordings take what they take
    (short sessions, few epochs); everything else is the shipped script.
    """
    import os
    import re
    import shutil
    import subprocess

    bash = shutil.which("bash")
    if bash is None:
        pytest.skip("needs bash")
    bin_dir = Path(sys.executable).parent
    env = {
        **os.environ,
        "PATH": f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}",
        "HANDTOOL_PROGRESS": "0",
        "SESSIONS": "2",
        "SECONDS_PER_SESSION": "20",
        "EPOCHS": "5",
    }
    run = subprocess.run(
        [bash, str(EXAMPLES / "workflow.sh"), str(tmp_path / "wf")],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    out, err = run.stdout, run.stderr
    assert run.returncode == 0, err[-4000:]
    assert "leave-one-out error" in err  # the jaw fit, hands-free
    assert "static pose of 12 sensors captured" in err
    lags = [line for line in err.splitlines() if "lag: tracker lags glove" in line]
    assert len(lags) == 3, lags
    # one surgeon on both devices: the three sessions agree on a small lag with
    # a tight correlation (two emulators playing their own sessions gave
    # -417 ms, unsure); the 2 ms standard-error bar of 'confident' is crossed
    # now and then when a loaded machine jitters the host timestamps (2.03 and
    # 2.79 ms seen), so most sessions, not all, must clear it
    found = [
        re.search(r"by (-?[\d.]+) ms \+- ([\d.]+) ms \(correlation ([\d.]+)", x)
        for x in lags
    ]
    assert all(found), lags
    lag_ms = [float(m.group(1)) for m in found]
    assert max(lag_ms) - min(lag_ms) < 5.0 and max(map(abs, lag_ms)) < 30.0, lags
    assert all(float(m.group(3)) >= 0.99 for m in found), lags
    assert sum("NOT confident" not in x for x in lags) >= 2, lags
    assert "constant" not in err, err[-4000:]  # the jaw varies: no DataWarning
    assert out.count("jaw ") >= 2, out  # Table 1 of train and of evaluate
    assert '"jaw":' in out.splitlines()[-1], out[-2000:]  # teleop's commands
    (tmp_path / "wf" / "workflow.log").write_text(out + err)
