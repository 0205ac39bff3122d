"""One paper-protocol fit: handtool's DFNN against a plain eager torch loop and Keras.

Targets (issue 13), side by side in this process on one core:

- speed: one fit of the study's protocol (DFNN 2 x 20, Adam 1e-3, MSE,
  batch 32, 200 epochs, 8,000 rows) at least 15x faster than Keras and no
  slower than a plain eager torch loop (autograd, fused Adam, the tensors
  held once, batches sliced from a fresh permutation each epoch);
- accuracy: over at least 5 seeds (10 by default), handtool's study pipeline and a plain
  torch loop with the same protocol (standardised X and y, the same net,
  optimiser, epochs and batch) on sessions held out of the simulator's
  data; handtool's mean RMSE within 3 % of the
  plain loop's, or better, with the spread over seeds and the standard
  error of the difference of the means. The held-out sessions are the
  first fold of ``GroupKFold(3)`` (2 of the 6). A paired run gives the
  plain loop the initial weights and batch orders of handtool's fits, so
  the per-seed difference is the implementations' alone.

Keras is timed when ``tensorflow`` (``pip install tensorflow-cpu``) is
installed, with one intra- and inter-op thread; otherwise it is skipped with
a message. ``HANDTOOL_BENCH_EPOCHS`` (default 200) and
``HANDTOOL_BENCH_SEEDS`` (default 10) shorten the runs for a quick look; the
targets are stated for 200 epochs. ``HANDTOOL_BENCH_FIT=speed`` or
``=accuracy`` runs one of the two parts.
"""

from __future__ import annotations

import os
import time

import numpy as np
import torch
from sklearn.model_selection import GroupKFold
from sklearn.preprocessing import StandardScaler

from benchmarks._util import pin_one_core, plain_torch_fit, print_table
from handtool.datasets import make_hand_tool_dataset
from handtool.estimators import (
    DFNNRegressor,
    collect_fits,
    fit_pending,
    make_study_pipeline,
)
from handtool.metrics import rmse_per_output

EPOCHS = int(os.environ.get("HANDTOOL_BENCH_EPOCHS", "200"))
SEEDS = int(os.environ.get("HANDTOOL_BENCH_SEEDS", "10"))
PARTS = os.environ.get("HANDTOOL_BENCH_FIT", "speed,accuracy").split(",")
N_FIT = 8_000
BATCH = 32


def _keras_fit(X: np.ndarray, y: np.ndarray, *, epochs: int):
    """The same fit in Keras, or None when tensorflow is not installed."""
    try:
        os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
        import tensorflow as tf
    except ImportError:
        return None
    tf.config.threading.set_intra_op_parallelism_threads(1)
    tf.config.threading.set_inter_op_parallelism_threads(1)
    keras = tf.keras
    keras.utils.set_random_seed(0)
    model = keras.Sequential(
        [
            keras.Input((X.shape[1],)),
            keras.layers.Dense(20, activation="relu"),
            keras.layers.Dense(20, activation="relu"),
            keras.layers.Dense(y.shape[1]),
        ]
    )
    model.compile(optimizer=keras.optimizers.Adam(1e-3), loss="mse")
    model.fit(X, y, batch_size=BATCH, epochs=epochs, shuffle=True, verbose=0)
    return model


def _timed(fn):
    wall, cpu = time.perf_counter(), time.process_time()
    out = fn()
    return time.perf_counter() - wall, time.process_time() - cpu, out


def speed() -> None:
    ds = make_hand_tool_dataset(random_state=0)
    X = StandardScaler().fit_transform(ds.X[:N_FIT])
    y = StandardScaler().fit_transform(ds.y[:N_FIT])
    steps = EPOCHS * int(np.ceil(len(X) / BATCH))
    print(
        f"one fit: DFNN 2 x 20, Adam 1e-3, batch {BATCH}, {EPOCHS} epochs, "
        f"{len(X)} rows ({steps} steps), one core"
    )
    # First calls (imports, kernel selection) are not counted.
    DFNNRegressor(max_epochs=1, random_state=0).fit(X[:256], y[:256])
    plain_torch_fit(X[:256], y[:256], epochs=1)
    peers = {
        "handtool DFNNRegressor": lambda: DFNNRegressor(
            max_epochs=EPOCHS, batch_size=BATCH, random_state=0
        ).fit(X, y),
        "plain eager torch loop": lambda: plain_torch_fit(
            X, y, epochs=EPOCHS, batch=BATCH
        ),
    }
    if _keras_fit(X[:64], y[:64], epochs=1) is None:
        print(
            "Keras: skipped (tensorflow is not installed: pip install tensorflow-cpu)"
        )
    else:
        peers["Keras"] = lambda: _keras_fit(X, y, epochs=EPOCHS)
    times = {name: _timed(fn)[:2] for name, fn in peers.items()}
    ours = times["handtool DFNNRegressor"][1]
    rows = [
        {
            "peer": name,
            "wall s": f"{wall:.2f}",
            "CPU s": f"{cpu:.2f}",
            "CPU us/step": f"{1e6 * cpu / steps:.0f}",
            "x handtool (CPU)": f"{cpu / ours:.2f}",
        }
        for name, (wall, cpu) in times.items()
    ]
    print_table(rows, list(rows[0]))
    plain = times["plain eager torch loop"][1] / ours
    print(
        f"plain eager torch / handtool = {plain:.2f} (target >= 1: "
        f"{'met' if plain >= 1 else 'NOT met'})"
    )
    if "Keras" in times:
        keras = times["Keras"][1] / ours
        print(
            f"Keras / handtool = {keras:.2f} (target >= 15: "
            f"{'met' if keras >= 15 else 'NOT met'})"
        )


def _spread(name: str, v: np.ndarray) -> dict[str, str]:
    return {
        "model": name,
        "mean RMSE": f"{v.mean():.3f}",
        "sd": f"{v.std(ddof=1) if len(v) > 1 else 0:.3f}",
        "min": f"{v.min():.3f}",
        "max": f"{v.max():.3f}",
        "per seed": " ".join(f"{x:.2f}" for x in v),
    }


def _held_out_rmse(y_true: np.ndarray, y_pred: np.ndarray) -> float:
    return float(np.mean(rmse_per_output(y_true, y_pred)))


def accuracy() -> None:
    """handtool's study pipeline against the plain loop, unpaired and paired.

    Unpaired: the plain loop draws its own initialisation and order from its
    seed (torch's default init, ``torch.randperm``). Paired: the plain loop
    starts from the weights handtool's fit started from and takes the same
    batch order, so any difference is the implementation's (the kernel,
    the pipeline's scaling, float64 predict), not the draws'.
    """
    ds = make_hand_tool_dataset(random_state=0)
    train, test = next(GroupKFold(n_splits=3).split(ds.X, ds.y, ds.groups))
    print(
        f"\naccuracy: {len(train)} training rows, {len(test)} held-out rows (2 of "
        f"{ds.n_sessions} sessions), {SEEDS} seeds, {EPOCHS} epochs; mean over the "
        "outputs of the held-out RMSE (degrees)"
    )
    models = {}
    with collect_fits() as jobs:  # the seeds train as one stack
        for seed in range(SEEDS):
            model = make_study_pipeline("dfnn", max_epochs=EPOCHS, random_state=seed)
            models[seed] = model.fit(ds.X[train], ds.y[train])
    # What each fit starts from and the order it takes (benchmark-only access).
    specs = [job.estimator._net_spec(job) for job in jobs]
    fit_pending(jobs)
    sx = StandardScaler().fit(ds.X[train])
    sy = StandardScaler().fit(ds.y[train])
    Xs = sx.transform(ds.X[train]).astype(np.float32)
    ys = sy.transform(ds.y[train]).astype(np.float32)
    gap = max(float(np.abs(s.X - Xs).max()) for s in specs)
    gap_y = max(float(np.abs(s.y - ys).max()) for s in specs)
    X_test = torch.from_numpy(sx.transform(ds.X[test]).astype(np.float32))

    def plain_rmse(**kwargs) -> float:
        net, _ = plain_torch_fit(Xs, ys, epochs=EPOCHS, batch=BATCH, **kwargs)
        with torch.no_grad():
            pred = net(X_test).numpy()
        return _held_out_rmse(ds.y[test], sy.inverse_transform(pred))

    ours, plain, paired = [], [], []
    for seed in range(SEEDS):
        ours.append(_held_out_rmse(ds.y[test], models[seed].predict(ds.X[test])))
        plain.append(plain_rmse(seed=seed))
        spec = specs[seed]
        paired.append(plain_rmse(seed=seed, init=spec.init, order_seed=spec.order_seed))
    ours, plain, paired = np.array(ours), np.array(plain), np.array(paired)
    print_table(
        [
            _spread("handtool study pipeline", ours),
            _spread("plain torch loop (own seed)", plain),
            _spread("plain, handtool's init and order", paired),
        ],
        ["model", "mean RMSE", "sd", "min", "max", "per seed"],
    )
    n = len(ours)
    ratio = ours.mean() / plain.mean()
    diff = ours.mean() - plain.mean()
    if n > 1:
        se = float(np.sqrt(ours.var(ddof=1) / n + plain.var(ddof=1) / n))
        z = f"{diff / se:+.2f} standard errors" if se > 0 else "no spread"
    else:
        se, z = float("nan"), "one seed: no spread"
    print(
        f"handtool / plain mean RMSE = {ratio:.3f} (target <= 1.03: "
        f"{'met' if ratio <= 1.03 else 'NOT met'}); difference of the means "
        f"{diff:+.3f} deg, standard error {se:.3f} ({z})"
    )
    d = ours - paired
    print(
        f"paired (same init and order): handtool / plain mean RMSE = "
        f"{ours.mean() / paired.mean():.4f}; per-seed difference mean {d.mean():+.4f} "
        f"deg, sd {d.std(ddof=1) if n > 1 else 0:.4f}, max |d| {np.abs(d).max():.4f}; "
        f"inputs / targets as handtool's pipeline scaled them against the plain "
        f"loop's StandardScalers, max abs difference {gap:.1e} / {gap_y:.1e}"
    )


def main() -> None:
    pin_one_core()
    unknown = sorted(set(PARTS) - {"speed", "accuracy"})
    if unknown:
        raise SystemExit(
            f"HANDTOOL_BENCH_FIT={','.join(PARTS)!r} names {unknown}; use speed, "
            "accuracy or both (comma-separated)."
        )
    if "speed" in PARTS:
        speed()
    if "accuracy" in PARTS:
        accuracy()


if __name__ == "__main__":
    main()
