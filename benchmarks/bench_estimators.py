"""Estimators: fit cost against a bare torch loop and sklearn, and held-out accuracy.

Targets (issue 4), on one CPU core:

- fit of the study's protocol (2 x 20 DFNN, 200 epochs, 8,000 samples,
  batch 32) within 1.3x of a bare torch training loop with the same batch
  size, epochs and optimiser, and against sklearn's ``MLPRegressor`` of the
  same size;
- accuracy on held-out simulated sessions (``GroupKFold`` by session) for
  DFNN, LSTM, ``MLPRegressor``, tree, SVR and linear, as per-output RMSE in
  degrees. The LSTM should beat the DFNN and both should beat the MLP; a
  last table puts DFNN and LSTM side by side where the past carries more
  information (a split within sessions, and a simulated grip lag of 0.3 s
  instead of 40 ms), which is how the benchmark answers "why not".

Peers run side by side in this process; ratios are printed. The bare loop
is the tightest idiomatic torch loop: the tensors held once, mini-batches
sliced from a fresh permutation each epoch, ``zero_grad / forward / MSE /
backward / step`` and ``loss.item()`` (what skorch records per batch).

``HANDTOOL_BENCH_EPOCHS`` (default 200) shortens the fit benchmark for a
quick look; the targets are stated for 200.
"""

from __future__ import annotations

import dataclasses
import os
import time
import warnings

import numpy as np
from sklearn.exceptions import ConvergenceWarning
from sklearn.model_selection import GroupKFold
from sklearn.neural_network import MLPRegressor
from sklearn.preprocessing import StandardScaler

from benchmarks._util import pin_one_core, plain_torch_fit, print_table
from handtool.datasets import Surgeon, make_hand_tool_dataset
from handtool.estimators import DFNNRegressor, make_study_pipeline
from handtool.metrics import rmse_per_output

EPOCHS = int(os.environ.get("HANDTOOL_BENCH_EPOCHS", "200"))
N_FIT = 8_000
BATCH = 32


def _peers(X: np.ndarray, y: np.ndarray):
    """name -> fit(epochs) returning the final epoch's training MSE."""

    def dfnn(epochs: int) -> float:
        model = DFNNRegressor(
            n_layers=2, n_units=20, max_epochs=epochs, batch_size=BATCH, random_state=0
        )
        return model.fit(X, y).loss_curve_[-1]

    def mlp(epochs: int) -> float:
        model = MLPRegressor(
            hidden_layer_sizes=(20, 20),
            solver="adam",
            learning_rate_init=1e-3,
            batch_size=BATCH,
            max_iter=epochs,
            tol=0.0,
            n_iter_no_change=epochs + 1,
            shuffle=True,
            random_state=0,
        )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            model.fit(X, y)
        return 2 * model.loss_curve_[-1]  # sklearn's loss is half the MSE (+ tiny L2)

    return {
        "bare torch loop": lambda epochs: plain_torch_fit(
            X, y, epochs=epochs, batch=BATCH, record_loss=True
        )[1],
        "DFNNRegressor": dfnn,
        "sklearn MLPRegressor": mlp,
    }


def _timed(fn, *args):
    """(wall s, CPU s of this process, result)."""
    wall, cpu = time.perf_counter(), time.process_time()
    out = fn(*args)
    return time.perf_counter() - wall, time.process_time() - cpu, out


def _fit_benchmark(X: np.ndarray, y: np.ndarray) -> None:
    print(
        f"fit: 2 x 20 net, {EPOCHS} epochs, {len(X)} samples, batch {BATCH}, one core"
    )
    steps = EPOCHS * np.ceil(len(X) / BATCH)
    peers = _peers(X, y)
    plain_torch_fit(
        X[:256], y[:256], epochs=1
    )  # first-call kernel selection, not counted
    wall, cpu, losses = {}, {}, {}
    for name, fit in peers.items():
        wall[name], cpu[name], losses[name] = _timed(fit, EPOCHS)
    # On a shared machine another process can take the core in the middle of
    # one peer's run and not another's: the CPU time of this process is the
    # robust figure, and short fits in interleaved rounds (the fastest kept)
    # check it.
    rounds, short = 5, max(EPOCHS // 20, 1)
    best = dict.fromkeys(peers, np.inf)
    for _ in range(rounds):
        for name, fit in peers.items():
            best[name] = min(best[name], _timed(fit, short)[1])
    short_steps = short * np.ceil(len(X) / BATCH)
    bare = "bare torch loop"
    rows = [
        {
            "peer": name,
            "wall s": f"{wall[name]:.2f}",
            "CPU s": f"{cpu[name]:.2f}",
            "x bare (CPU)": f"{cpu[name] / cpu[bare]:.2f}",
            "CPU us/step": f"{1e6 * cpu[name] / steps:.0f}",
            f"best of {rounds}x{short} ep, CPU us/step": f"{1e6 * best[name] / short_steps:.0f}",
            "x bare (best)": f"{best[name] / best[bare]:.2f}",
            "final train MSE": f"{losses[name]:.4f}",
        }
        for name in peers
    ]
    print_table(rows, list(rows[0]))
    for label, times in (
        ("protocol run, CPU time", cpu),
        ("best of rounds, CPU time", best),
    ):
        ratio = times["DFNNRegressor"] / times[bare]
        verdict = "met" if ratio <= 1.3 else "NOT met"
        print(
            f"{label}: DFNNRegressor / bare torch = {ratio:.2f} (target <= 1.3: "
            f"{verdict}); DFNNRegressor / MLPRegressor = "
            f"{times['DFNNRegressor'] / times['sklearn MLPRegressor']:.2f}"
        )


def _fit_predict(model, X, y, groups, train, test):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        if _is_lstm(model):
            model.fit(X[train], y[train], model__groups=groups[train])
            return model.predict(X[test], groups=groups[test])
        model.fit(X[train], y[train])
        return model.predict(X[test])


def _is_lstm(model) -> bool:
    return type(model.regressor.named_steps["model"]).__name__ == "LSTMRegressor"


def _held_out_rmse(model, ds, splits) -> tuple[np.ndarray, float]:
    per_fold, fit_s = [], 0.0
    for train, test in splits:
        start = time.perf_counter()
        pred = _fit_predict(model, ds.X, ds.y, ds.groups, train, test)
        fit_s += time.perf_counter() - start
        per_fold.append(rmse_per_output(ds.y[test], pred))
    return np.mean(per_fold, axis=0), fit_s / len(splits)


def _rmse_row(name: str, rmse: np.ndarray, targets, extra: str = "") -> dict:
    row = {"model": name}
    row.update({t: f"{v:.2f}" for t, v in zip(targets, rmse, strict=True)})
    row["mean"] = f"{rmse.mean():.2f}"
    row["fit s/fold"] = extra
    return row


def _accuracy_benchmark(ds) -> None:
    n_splits = 3
    splits = list(GroupKFold(n_splits=n_splits).split(ds.X, ds.y, ds.groups))
    peers = {
        "DFNN 2x20": make_study_pipeline("dfnn", random_state=0),
        "LSTM 2x20": make_study_pipeline("lstm", random_state=0),
        "MLPRegressor 2x20": make_study_pipeline("mlp", random_state=0),
        "tree": make_study_pipeline("tree", min_samples_leaf=5, random_state=0),
        "SVR (RBF)": make_study_pipeline("svr"),
        "linear": make_study_pipeline("linear"),
    }
    print(
        f"\naccuracy: {len(ds.X)} rows, {ds.n_sessions} sessions, GroupKFold({n_splits}) by "
        "session (held-out surgeons' sessions); RMSE in degrees (wrap-aware), mean over folds"
    )
    rows, means = [], {}
    for name, model in peers.items():
        rmse, fit_s = _held_out_rmse(model, ds, splits)
        means[name] = rmse.mean()
        rows.append(_rmse_row(name, rmse, ds.target_names, f"{fit_s:.1f}"))
        print(f"  ... {name} done", flush=True)
    rows.append(
        _rmse_row(
            "sensor-noise floor (y vs y_true)",
            rmse_per_output(ds.y, ds.y_true),
            ds.target_names,
            "-",
        )
    )
    print_table(rows, ["model", *ds.target_names, "mean", "fit s/fold"])
    print(
        f"mean RMSE ratios: LSTM/DFNN = {means['LSTM 2x20'] / means['DFNN 2x20']:.2f}, "
        f"DFNN/MLP = {means['DFNN 2x20'] / means['MLPRegressor 2x20']:.2f}, "
        f"LSTM/MLP = {means['LSTM 2x20'] / means['MLPRegressor 2x20']:.2f}"
    )
    _why_not_the_lstm(ds)


def _why_not_the_lstm(ds) -> None:
    """DFNN vs LSTM where the time structure differs: within sessions, and with a longer lag."""
    print(
        "\nDFNN vs LSTM where there is more to gain from the past (mean RMSE, degrees):"
    )
    rows = []
    # 1. Same surgeons, later in time: the first 80 % of every session trains.
    g = ds.groups
    train = np.concatenate(
        [np.flatnonzero(g == k)[: int(0.8 * (g == k).sum())] for k in np.unique(g)]
    )
    test = np.setdiff1d(np.arange(len(g)), train)
    within = {}
    for name in ("dfnn", "lstm"):
        pred = _fit_predict(
            make_study_pipeline(name, random_state=0), ds.X, ds.y, g, train, test
        )
        within[name] = rmse_per_output(ds.y[test], pred).mean()
    rows.append(
        {
            "case": "same surgeons, last 20 % of each session held out",
            "DFNN": f"{within['dfnn']:.2f}",
            "LSTM": f"{within['lstm']:.2f}",
            "LSTM/DFNN": f"{within['lstm'] / within['dfnn']:.2f}",
        }
    )
    # 2. The simulator's grip compliance lag raised from 40 ms (about one row) to 0.3 s.
    surgeons = [
        dataclasses.replace(Surgeon.random(k, name=f"surgeon{k}"), grip_lag_s=0.3)
        for k in range(3)
    ]
    lagged = make_hand_tool_dataset(random_state=0, surgeons=surgeons)
    splits = list(GroupKFold(n_splits=3).split(lagged.X, lagged.y, lagged.groups))
    held = {
        name: _held_out_rmse(make_study_pipeline(name, random_state=0), lagged, splits)[
            0
        ].mean()
        for name in ("dfnn", "lstm")
    }
    rows.append(
        {
            "case": "grip lag 0.3 s (not 40 ms), GroupKFold(3) by session",
            "DFNN": f"{held['dfnn']:.2f}",
            "LSTM": f"{held['lstm']:.2f}",
            "LSTM/DFNN": f"{held['lstm'] / held['dfnn']:.2f}",
        }
    )
    print_table(rows, ["case", "DFNN", "LSTM", "LSTM/DFNN"])


def main() -> None:
    pin_one_core()
    ds = make_hand_tool_dataset(random_state=0)
    X = StandardScaler().fit_transform(ds.X[:N_FIT])
    y = StandardScaler().fit_transform(ds.y[:N_FIT])
    _fit_benchmark(X, y)
    if os.environ.get("HANDTOOL_BENCH_SKIP_ACCURACY"):
        return
    _accuracy_benchmark(ds)


if __name__ == "__main__":
    main()
