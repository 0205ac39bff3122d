"""Check the ``device="cuda"`` path: fit, predict and save on a GPU, load on a CPU.

Not a benchmark (``python -m benchmarks`` does not run it: its name does not
start with ``bench_``). Run it on a machine with CUDA::

    python benchmarks/check_cuda.py

It fits a DFNN and an LSTM on ``cuda``, checks that predictions, the
stepper and a weights-only reload agree, trains stacks of DFNNs and LSTMs
with the engine (``collect_fits`` / ``fit_pending``) on ``cuda`` and checks
each network against its CPU fit, pickles the fitted Pipelines and
the weights, and loads both in a fresh process that cannot see the GPU
(``CUDA_VISIBLE_DEVICES=""``), where predictions must match the GPU run.
Exits non-zero with a message on the first failure; prints ``OK`` at the end.
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

_CHILD = r"""
import os, pickle, sys, warnings
import numpy as np
import torch
assert not torch.cuda.is_available(), "the child must not see a GPU"
from handtool.estimators import load_weights
from handtool.streaming import make_stepper
folder = sys.argv[1]
data = np.load(os.path.join(folder, "data.npz"))
X, groups = data["X"], data["groups"]
for kind in ("dfnn", "lstm"):
    expected = data[f"pred_{kind}"]
    kw = {"groups": groups} if kind == "lstm" else {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # skorch: 'CUDA not available, loading on cpu'
        with open(os.path.join(folder, f"{kind}.pkl"), "rb") as f:
            pipe = pickle.load(f)
    got = pipe.predict(X, **kw)
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-5, err_msg=f"{kind} pickle")
    stepped = make_stepper(pipe).run(X, groups=groups if kind == "lstm" else None)
    np.testing.assert_allclose(stepped, expected, rtol=1e-5, atol=1e-5, err_msg=f"{kind} stepper")
    model = load_weights(os.path.join(folder, f"{kind}.pt"))  # device="cpu"
    raw = model.predict(data["Xs"], **kw)
    np.testing.assert_allclose(raw, data[f"raw_{kind}"], rtol=1e-5, atol=1e-5, err_msg=f"{kind} weights")
    print(f"  cpu child: {kind} pickle, stepper and weights-only load agree with the GPU run")
"""


def _check_engine() -> None:
    """fit_pending on cuda: a stack of K networks agrees with their CPU fits."""
    from handtool.datasets import make_hand_tool_dataset
    from handtool.estimators import collect_fits, fit_pending, make_study_pipeline

    ds = make_hand_tool_dataset(n_sessions=3, duration_s=20.0, random_state=0)
    X, y, groups = ds.X, ds.y, ds.groups
    for kind in ("dfnn", "lstm"):
        fit_kw = {"model__groups": groups} if kind == "lstm" else {}
        kw = {"groups": groups} if kind == "lstm" else {}
        params = [
            {"n_units": units, "random_state": seed}
            for units in (10, 20)
            for seed in (0, 1)
        ]
        gpu = [
            make_study_pipeline(kind, max_epochs=3, device="cuda", **p) for p in params
        ]
        start = time.perf_counter()
        with collect_fits() as jobs:
            for pipe in gpu:
                pipe.fit(X, y, **fit_kw)
        fit_pending(jobs)
        took = time.perf_counter() - start
        for pipe, p in zip(gpu, params, strict=True):
            cpu = make_study_pipeline(kind, max_epochs=3, **p).fit(X, y, **fit_kw)
            np.testing.assert_allclose(
                pipe.predict(X, **kw),
                cpu.predict(X, **kw),
                rtol=1e-3,
                atol=1e-3,
                err_msg=f"{kind} engine on cuda vs cpu ({p})",
            )
        print(
            f"  gpu: engine, {len(jobs)} {kind} networks as one stack in {took:.1f} s; "
            "each agrees with its CPU fit"
        )


def main() -> int:
    import torch

    if not torch.cuda.is_available():
        print("no CUDA device: nothing to check (run this on a GPU machine)")
        return 0
    from handtool.datasets import make_hand_tool_dataset
    from handtool.estimators import load_weights, make_study_pipeline, save_weights
    from handtool.streaming import make_stepper

    print(f"torch {torch.__version__}, {torch.cuda.get_device_name(0)}")
    ds = make_hand_tool_dataset(n_sessions=4, duration_s=30.0, random_state=0)
    X, y, groups = ds.X, ds.y, ds.groups
    folder = Path(tempfile.mkdtemp(prefix="handtool-cuda-"))
    saved = {"X": X, "groups": groups}
    for kind in ("dfnn", "lstm"):
        pipe = make_study_pipeline(kind, max_epochs=30, device="cuda", random_state=0)
        start = time.perf_counter()
        if kind == "lstm":
            pipe.fit(X, y, model__groups=groups)
        else:
            pipe.fit(X, y)
        fit_s = time.perf_counter() - start
        model = pipe.regressor_.named_steps["model"]
        device = next(model.net_.module_.parameters()).device
        assert device.type == "cuda", f"{kind}: the net trained on {device}, not cuda"
        kw = {"groups": groups} if kind == "lstm" else {}
        pred = pipe.predict(X, **kw)
        assert np.isfinite(pred).all(), f"{kind}: non-finite predictions"
        stepped = make_stepper(pipe).run(X, groups=groups if kind == "lstm" else None)
        np.testing.assert_allclose(
            stepped, pred, rtol=1e-5, atol=1e-5, err_msg=f"{kind} stepper"
        )
        # Same random_state on cuda twice: same predictions (within GPU nondeterminism).
        again = make_study_pipeline(kind, max_epochs=2, device="cuda", random_state=0)
        again2 = make_study_pipeline(kind, max_epochs=2, device="cuda", random_state=0)
        fit_kw = {"model__groups": groups} if kind == "lstm" else {}
        a = again.fit(X, y, **fit_kw).predict(X, **kw)
        b = again2.fit(X, y, **fit_kw).predict(X, **kw)
        np.testing.assert_allclose(
            a, b, rtol=1e-3, atol=1e-3, err_msg=f"{kind} determinism"
        )
        Xs = pipe.regressor_.named_steps["scale"].transform(X)
        saved[f"pred_{kind}"] = pred
        saved["Xs"] = Xs
        saved[f"raw_{kind}"] = model.predict(Xs, **kw)
        save_weights(model, folder / f"{kind}.pt")
        reloaded = load_weights(folder / f"{kind}.pt", device="cuda")
        np.testing.assert_allclose(
            reloaded.predict(Xs, **kw),
            saved[f"raw_{kind}"],
            atol=1e-9,
            err_msg=f"{kind} reload",
        )
        with open(folder / f"{kind}.pkl", "wb") as f:
            pickle.dump(pipe, f)
        print(
            f"  gpu: {kind} fit {fit_s:.1f} s on {device}; predict, stepper, save, reload agree"
        )
    _check_engine()
    np.savez(folder / "data.npz", **saved)
    env = {**os.environ, "CUDA_VISIBLE_DEVICES": ""}
    done = subprocess.run(
        [sys.executable, "-c", _CHILD, str(folder)],
        env=env,
        capture_output=True,
        text=True,
    )
    sys.stdout.write(done.stdout)
    if done.returncode:
        sys.stderr.write(done.stderr)
        print("FAILED: loading the GPU-trained models on a CPU")
        return 1
    print("OK")
    return 0


if __name__ == "__main__":
    sys.exit(main())
