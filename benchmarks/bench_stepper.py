"""Real-time steppers: one-sample latency against the other ways to predict a row.

Targets (issue 4), on one CPU core:

- DFNN stepper p50 within 2x of a plain numpy forward pass of the same
  weights;
- LSTM step p50 under 50 us;
- the whole Pipeline step (JointAngles -> StandardScaler -> selector -> PCA
  -> DFNN -> target inverse transform) p99 under 100 us.

Peers, side by side in one process, each called on one row:

- ``step(row)`` (a new array each call) against ``step(row, out=buf)``
  (nothing allocated), for the DFNN and the whole Pipeline: what the safe
  default costs;

- the stepper (:func:`handtool.streaming.make_stepper`), with its input
  check (width, finiteness) on;
- a plain numpy forward pass of the same weights, written the obvious way
  (``h = np.maximum(W @ h + b, 0)``, allocating as it goes);
- skorch's ``net_.predict`` on a (1, n) row, our ``predict``, the torch
  module under ``no_grad``, and scikit-learn's ``MLPRegressor.predict`` of
  the same size;
- for the LSTM, torch's ``nn.LSTM`` stepped with its state, and batch
  ``predict`` over a session divided by its length.
"""

from __future__ import annotations

import copy
import time
import warnings

import numpy as np
import torch
from sklearn.exceptions import ConvergenceWarning
from sklearn.neural_network import MLPRegressor

from benchmarks._util import pin_one_core, print_table, timings_us
from handtool.datasets import make_hand_tool_dataset
from handtool.estimators import DFNNRegressor, LSTMRegressor, make_study_pipeline
from handtool.streaming import make_stepper

REPEAT = 20_000


def _cpu_timings_us(fn, *, repeat: int, warmup: int = 50) -> np.ndarray:
    """Per-call CPU time of this thread (``time.thread_time_ns``), microseconds.

    On a shared machine the wall-clock p99 of a 20 us call is the scheduler's
    time slice given to another process; the thread's CPU time is the cost of
    the code itself.
    """
    for _ in range(warmup):
        fn()
    out = np.empty(repeat)
    clock = time.thread_time_ns
    for i in range(repeat):
        t0 = clock()
        fn()
        out[i] = (clock() - t0) / 1e3
    return out


def _row(
    rows: list, name: str, t: np.ndarray, ref: float | None = None, cpu=None
) -> None:
    p50, p99 = np.percentile(t, [50, 99])
    rows.append(
        {
            "peer": name,
            "p50 us": f"{p50:.1f}",
            "p99 us": f"{p99:.1f}",
            "p99 cpu us": "" if cpu is None else f"{np.percentile(cpu, 99):.1f}",
            "p50 / numpy": "" if ref is None else f"{p50 / ref:.2f}",
        }
    )


def _cycle(X: np.ndarray):
    """A function returning the next row of X on each call (cheap, no allocation)."""
    rows = list(X)
    state = {"i": 0}

    def next_row():
        i = state["i"] = (state["i"] + 1) % len(rows)
        return rows[i]

    return next_row


def _dfnn(X, y) -> None:
    model = DFNNRegressor(n_layers=2, n_units=20, max_epochs=2, random_state=0).fit(
        X, y
    )
    stepper = make_stepper(model)
    linears = model._predict_module_.linears()
    weights = [(lin.weight.numpy().copy(), lin.bias.numpy().copy()) for lin in linears]

    def numpy_forward(x):
        h = x
        for w, b in weights[:-1]:
            h = np.maximum(w @ h + b, 0.0)
        w, b = weights[-1]
        return w @ h + b

    nxt = _cycle(X)
    x0 = X[0]
    np.testing.assert_allclose(stepper.step(x0), numpy_forward(x0), rtol=1e-12)
    buf = np.empty(stepper.n_outputs_)
    module = model.net_.module_
    x32 = torch.from_numpy(X[:1].astype(np.float32))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        mlp = MLPRegressor(hidden_layer_sizes=(20, 20), max_iter=2, random_state=0).fit(
            X, y
        )

    def torch_forward():
        with torch.no_grad():
            return module(x32)

    times = {
        "numpy forward (same weights)": timings_us(
            lambda: numpy_forward(nxt()), repeat=REPEAT
        ),
        "DFNN stepper": timings_us(lambda: stepper.step(nxt()), repeat=REPEAT),
        "DFNN stepper, out=buf": timings_us(
            lambda: stepper.step(nxt(), out=buf), repeat=REPEAT
        ),
        "torch module, no_grad": timings_us(torch_forward, repeat=REPEAT // 4),
        "DFNNRegressor.predict (1 row)": timings_us(
            lambda: model.predict(nxt()[None]), repeat=REPEAT // 10
        ),
        "skorch net_.predict (1 row)": timings_us(
            lambda: model.net_.predict(nxt()[None].astype(np.float32)),
            repeat=REPEAT // 10,
        ),
        "MLPRegressor.predict (1 row)": timings_us(
            lambda: mlp.predict(nxt()[None]), repeat=REPEAT // 10
        ),
    }
    ref = float(np.median(times["numpy forward (same weights)"]))
    cpu = {"DFNN stepper": _cpu_timings_us(lambda: stepper.step(nxt()), repeat=REPEAT)}
    rows: list = []
    for name, t in times.items():
        _row(rows, name, t, ref, cpu.get(name))
    print("DFNN 2 x 20, 15 joint angles -> 4 targets, one row per call")
    print_table(rows, ["peer", "p50 us", "p99 us", "p99 cpu us", "p50 / numpy"])
    ratio = np.median(times["DFNN stepper"]) / ref
    print(
        f"DFNN stepper p50 / numpy forward p50 = {ratio:.2f} (target <= 2: {'met' if ratio <= 2 else 'NOT met'})"
    )
    _copy_cost("DFNN", times["DFNN stepper"], times["DFNN stepper, out=buf"])


def _copy_cost(what: str, new: np.ndarray, out: np.ndarray) -> None:
    """What returning a new array costs a step, against ``out=buf`` (issue 11)."""
    a, b = float(np.median(new)), float(np.median(out))
    print(
        f"{what}: step(row) p50 {a:.2f} us (a new array), step(row, out=buf) p50 "
        f"{b:.2f} us: the copy costs {a - b:+.2f} us ({a / b:.3f}x)"
    )


def _lstm(X, y, groups) -> None:
    keep = groups < 2
    model = LSTMRegressor(n_layers=2, n_units=20, max_epochs=2, random_state=0)
    model.fit(X[keep], y[keep], groups=groups[keep])
    stepper = make_stepper(model)
    session = X[groups == 0]
    nxt = _cycle(session)
    module32 = copy.deepcopy(model._predict_module_).float()
    lstm, head = module32.lstm, module32.head
    state = {"hc": None}
    x32 = torch.from_numpy(session[:1, None].astype(np.float32))

    def torch_step():
        with torch.no_grad():
            out, state["hc"] = lstm(x32, state["hc"])
            return head(out)

    times = {
        "LSTM stepper": timings_us(lambda: stepper.step(nxt()), repeat=REPEAT),
        "torch nn.LSTM step with state": timings_us(torch_step, repeat=REPEAT // 4),
    }
    batch = timings_us(lambda: model.predict(session), repeat=20, warmup=2) / len(
        session
    )
    cpu = {"LSTM stepper": _cpu_timings_us(lambda: stepper.step(nxt()), repeat=REPEAT)}
    rows: list = []
    for name, t in times.items():
        _row(rows, name, t, cpu=cpu.get(name))
    _row(rows, f"batch predict / row ({len(session)} rows)", batch)
    print("\nLSTM 2 x 20, stateful, one row per call")
    print_table(rows, ["peer", "p50 us", "p99 us", "p99 cpu us"])
    p50 = float(np.median(times["LSTM stepper"]))
    print(
        f"LSTM step p50 = {p50:.1f} us (target < 50: {'met' if p50 < 50 else 'NOT met'})"
    )


def _pipeline() -> None:
    ds = make_hand_tool_dataset(
        n_sessions=2, duration_s=30.0, representation="quaternions", random_state=0
    )
    model = make_study_pipeline(
        "dfnn",
        joint_angles=True,
        select=8,
        pca=5,
        encode_angles=[2],
        max_epochs=2,
        random_state=0,
    )
    model.regressor.set_params(select__method="mdi")
    model.fit(ds.X, ds.y)
    stepper = make_stepper(model)
    print(f"\nwhole Pipeline, 48 quaternion columns -> 4 targets:\n{stepper!r}")
    nxt = _cycle(ds.X)
    buf = np.empty(4)
    times = {
        "Pipeline stepper": timings_us(lambda: stepper.step(nxt()), repeat=REPEAT),
        "Pipeline stepper, out=buf": timings_us(
            lambda: stepper.step(nxt(), out=buf), repeat=REPEAT
        ),
        "Pipeline.predict (1 row)": timings_us(
            lambda: model.predict(nxt()[None]), repeat=REPEAT // 20
        ),
    }
    cpu = {
        "Pipeline stepper": _cpu_timings_us(lambda: stepper.step(nxt()), repeat=REPEAT)
    }
    rows: list = []
    for name, t in times.items():
        _row(rows, name, t, cpu=cpu.get(name))
    # Where a step's time goes: each stage alone, on the input it sees in the pipeline.
    row = ds.X[0]
    for name, _est, kind, stage in stepper.stages:
        x = row.copy()
        _row(
            rows,
            f"  stage {name} [{kind}]",
            timings_us(lambda s=stage, x=x: s.step(x), repeat=REPEAT // 4),
        )
        row = stage.step(x).copy()
    print_table(rows, ["peer", "p50 us", "p99 us", "p99 cpu us"])
    p99 = float(np.percentile(times["Pipeline stepper"], 99))
    p99_cpu = float(np.percentile(cpu["Pipeline stepper"], 99))
    print(
        f"Pipeline step p99 = {p99:.1f} us wall, {p99_cpu:.1f} us CPU "
        f"(target < 100: {'met' if p99 < 100 else 'NOT met'} wall, "
        f"{'met' if p99_cpu < 100 else 'NOT met'} CPU)"
    )
    ratio = np.median(times["Pipeline.predict (1 row)"]) / np.median(
        times["Pipeline stepper"]
    )
    print(f"Pipeline.predict / stepper (p50) = {ratio:.0f}x")
    _copy_cost(
        "Pipeline", times["Pipeline stepper"], times["Pipeline stepper, out=buf"]
    )


def main() -> None:
    pin_one_core()
    ds = make_hand_tool_dataset(n_sessions=3, duration_s=40.0, random_state=0)
    _dfnn(ds.X, ds.y)
    _lstm(ds.X, ds.y, ds.groups)
    _pipeline()


if __name__ == "__main__":
    main()
