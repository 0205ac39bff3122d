"""The training engine: K networks trained at once against K single fits, and a full grid.

Targets (issue 13), on one core unless said:

- K DFNNs (2 x 20, batch 32, 8,000 rows, different seeds) trained as one
  stack by :func:`~handtool.estimators.fit_pending`, against K separate
  ``fit`` calls: the time per network, and how close each stacked network
  ends to its own single fit (max |prediction difference|, same seed);
- the same for K LSTMs (2 x 20, window 64, batch 16), with a plain torch
  loop over the same windows (``nn.LSTM``, autograd, fused Adam) as the
  single-fit peer;
- the study's protocol at full size: a 5 x 5 grid (n_layers 1-5 x n_units
  10, 20, 40, 60, 80) x DFNN and LSTM x ``GroupKFold(5)`` x 200 epochs on
  the simulator's ~10,000 rows, in under 10 minutes on 2 cores. The jobs
  are collected with :func:`~handtool.estimators.collect_fits` through the
  study pipeline and trained with one ``fit_pending(jobs, n_jobs=2)`` call
  (stacks in two worker processes, one per core).

- where a stacked DFNN step's time goes (:func:`dfnn_step_split`): one
  stack's training under cProfile, split into the per-epoch gather, the
  forward and backward products, activations and their derivatives, the
  loss, Adam, the per-epoch work and the rest of the Python.

``HANDTOOL_BENCH_EPOCHS`` (default 200) sets the grid's epochs,
``HANDTOOL_BENCH_STACK_EPOCHS`` (default 20) the stacking comparison's;
``HANDTOOL_BENCH_GRID`` = ``dfnn``, ``lstm`` or ``both`` (default) picks the
grid's models.
"""

from __future__ import annotations

import cProfile
import os
import pstats
import time

import numpy as np
from sklearn.model_selection import GroupKFold
from sklearn.preprocessing import StandardScaler

from benchmarks._util import pin_one_core, print_table
from handtool.datasets import make_hand_tool_dataset
from handtool.estimators import (
    DFNNRegressor,
    collect_fits,
    fit_pending,
    make_study_pipeline,
)

EPOCHS = int(os.environ.get("HANDTOOL_BENCH_EPOCHS", "200"))
STACK_EPOCHS = int(os.environ.get("HANDTOOL_BENCH_STACK_EPOCHS", "20"))
GRID = os.environ.get("HANDTOOL_BENCH_GRID", "both")
LAYERS = (1, 2, 3, 4, 5)
UNITS = (10, 20, 40, 60, 80)


def stacking() -> None:
    ds = make_hand_tool_dataset(random_state=0)
    X = StandardScaler().fit_transform(ds.X[:8000])
    y = StandardScaler().fit_transform(ds.y[:8000])
    print(
        f"K DFNNs (2 x 20, batch 32, {STACK_EPOCHS} epochs, {len(X)} rows, seeds "
        "0..K-1) as one stack vs K single fits, one core"
    )
    DFNNRegressor(max_epochs=1, random_state=0).fit(X[:256], y[:256])  # warm-up
    singles = {}
    t_single = []
    for seed in range(3):
        start = time.process_time()
        singles[seed] = DFNNRegressor(max_epochs=STACK_EPOCHS, random_state=seed).fit(
            X, y
        )
        t_single.append(time.process_time() - start)
    single = float(np.median(t_single))
    rows = [
        {
            "K": 1,
            "CPU s": f"{single:.2f}",
            "s per network": f"{single:.2f}",
            "x single fits": "1.00",
            "max |pred diff| vs single fit": "0",
        }
    ]
    for K in (10, 50):
        models = [
            DFNNRegressor(max_epochs=STACK_EPOCHS, random_state=seed)
            for seed in range(K)
        ]
        start = time.process_time()
        with collect_fits() as jobs:
            for model in models:
                model.fit(X, y)
        fit_pending(jobs)
        took = time.process_time() - start
        diff = max(
            float(np.abs(models[s].predict(X) - singles[s].predict(X)).max())
            for s in singles
        )
        rows.append(
            {
                "K": K,
                "CPU s": f"{took:.2f}",
                "s per network": f"{took / K:.3f}",
                "x single fits": f"{single * K / took:.2f}",
                "max |pred diff| vs single fit": f"{diff:.2g}",
            }
        )
    print_table(rows, list(rows[0]))


def _dfnn_specs(K: int, depth: int, width: int, rows: int = 8000) -> list:
    """K DFNN specs (seeds 0..K-1, one epoch) on the simulator's first ``rows`` rows."""
    ds = make_hand_tool_dataset(random_state=0)
    X = StandardScaler().fit_transform(ds.X[:rows])
    y = StandardScaler().fit_transform(ds.y[:rows])
    with collect_fits() as jobs:
        for seed in range(K):
            DFNNRegressor(
                n_layers=depth, n_units=width, max_epochs=1, random_state=seed
            ).fit(X, y)
    return [job.estimator._net_spec(job) for job in jobs]


# What each part of the split is: (function, caller) pairs whose time it takes
# (caller None: the function's own time; "cum": its time with its callees).
_PARTS = {
    "gather (per epoch)": [("gather", "cum")],
    "forward products": [("mm", "forward")],
    "activations": [("relu_", "forward"), ("activate", "forward")],
    "backward products": [("mm", "backward"), ("mm_t", "backward")],
    "activation derivatives": [("relu_grad_", "backward"), ("backward", None)],
    "loss": [("step", None), ("sumsq", "step"), ("row_mask", "step")],
    "Adam": [("adam", "cum")],
    "per epoch (permutations, evaluation, stopping, curves)": [
        ("_train", None),
        ("permutation", "_train"),
    ],
}


def _split(stats: dict) -> dict[str, float]:
    def part(name: str, caller: str | None) -> float:
        total = 0.0
        for key, (_, _, own, cum, callers) in stats.items():
            if key[2] != name:
                continue
            if caller is None:
                total += own
            elif caller == "cum":
                total += cum
            else:
                total += sum(c[3] for k, c in callers.items() if k[2] == caller)
        return total

    out = {k: sum(part(*p) for p in parts) for k, parts in _PARTS.items()}
    out["other Python (calls, slicing, buffers)"] = sum(
        v[2] for v in stats.values()
    ) - sum(out.values())
    return out


def dfnn_step_split() -> None:
    """One epoch of three stacks under cProfile, one thread: us per step by part."""
    from threadpoolctl import threadpool_limits

    from handtool.estimators._stacked import train_stack

    print(
        "\nwhere a stacked DFNN step's time goes: one epoch (250 steps of batch 32 "
        "on 8,000 rows) under cProfile, one thread (the profiler adds some "
        "microseconds to every call, most to the smallest stack)"
    )
    cases = [(25, 4, 80), (5, 5, 80), (25, 4, 10), (1, 2, 20)]
    rows = []
    with threadpool_limits(limits=1):
        train_stack(_dfnn_specs(1, 1, 4, rows=256))  # warm-up
        for K, depth, width in cases:
            specs = _dfnn_specs(K, depth, width)
            profile = cProfile.Profile()
            profile.enable()
            train_stack(specs)
            profile.disable()
            split = _split(pstats.Stats(profile).stats)  # type: ignore[attr-defined]
            steps = 250
            total = sum(split.values())
            row = {"stack": f"K={K}, {depth} x {width}"}
            for name, seconds in split.items():
                row[name] = (
                    f"{seconds / steps * 1e6:.0f} ({100 * seconds / total:.0f} %)"
                )
            row["step, us"] = f"{total / steps * 1e6:.0f}"
            rows.append(row)
    for row in rows:  # one block per stack: the table is too wide for a line
        print(f"  {row['stack']}: {row['step, us']} us per step")
        for name in [*_PARTS, "other Python (calls, slicing, buffers)"]:
            print(f"    {name:55s} {row[name]:>12s} us")


def _plain_torch_lstm_epochs(model, X, y, groups, epochs: int) -> float:
    """CPU s per epoch of a plain torch loop over the windows ``model`` trains on."""
    import torch

    from handtool.estimators._modules import LSTMNet, MaskedMSELoss

    with collect_fits() as jobs:
        model.fit(X, y, groups=groups)
    Xw, yw = (torch.as_tensor(a) for a in jobs[0].fit_data)
    torch.manual_seed(0)
    net = LSTMNet(X.shape[1], y.shape[1], model.n_layers, model.n_units)
    opt = torch.optim.Adam(net.parameters(), lr=model.lr, fused=True)
    loss_fn = MaskedMSELoss()
    start = time.process_time()
    for _ in range(epochs):
        order = torch.randperm(len(Xw))
        for lo in range(0, len(Xw), model.batch_size):
            idx = order[lo : lo + model.batch_size]
            opt.zero_grad()
            loss_fn(net(Xw[idx]), yw[idx]).backward()
            opt.step()
    return (time.process_time() - start) / epochs


def lstm_stacking(epochs: int = 3) -> None:
    from handtool.estimators import LSTMRegressor

    ds = make_hand_tool_dataset(random_state=0)
    keep = np.isin(ds.groups, np.unique(ds.groups)[:5])
    X = StandardScaler().fit_transform(ds.X[keep])
    y = StandardScaler().fit_transform(ds.y[keep])
    groups = ds.groups[keep]
    print(
        f"\nK LSTMs (2 x 20, window 64, batch 16, {epochs} epochs, {len(X)} rows in "
        f"{len(np.unique(groups))} sessions) as one stack vs single fits, one core"
    )
    LSTMRegressor(max_epochs=1, random_state=0).fit(X[:500], y[:500])  # warm-up
    # The plain loop and the single fit in turns, three times: on a loaded
    # machine the median of the paired ratios moves less than one pair.
    plains, ones = [], []
    for _ in range(3):
        plains.append(_plain_torch_lstm_epochs(LSTMRegressor(), X, y, groups, epochs))
        start = time.process_time()
        single = LSTMRegressor(max_epochs=epochs, random_state=0).fit(
            X, y, groups=groups
        )
        ones.append((time.process_time() - start) / epochs)
    plain, one = float(np.median(plains)), float(np.median(ones))
    ratio = float(np.median(np.array(plains) / np.array(ones)))
    rows = [
        {
            "peer": "plain torch loop (nn.LSTM, autograd, fused Adam)",
            "CPU s per network-epoch": f"{plain:.3f}",
            "cost / handtool single fit": f"{ratio:.2f} (median of 3 pairs)",
        },
        {
            "peer": "handtool, one fit",
            "CPU s per network-epoch": f"{one:.3f}",
            "cost / handtool single fit": "1.00",
        },
    ]
    for K in (5, 25):
        models = [LSTMRegressor(max_epochs=epochs, random_state=s) for s in range(K)]
        start = time.process_time()
        with collect_fits() as jobs:
            for model in models:
                model.fit(X, y, groups=groups)
        fit_pending(jobs)
        per = (time.process_time() - start) / epochs / K
        diff = np.abs(
            models[0].predict(X, groups=groups) - single.predict(X, groups=groups)
        ).max()
        rows.append(
            {
                "peer": f"handtool, K = {K} as one stack (max |pred diff| vs single "
                f"fit {diff:.2g})",
                "CPU s per network-epoch": f"{per:.3f}",
                "cost / handtool single fit": f"{per / one:.2f}",
            }
        )
    print_table(rows, list(rows[0]))


def grid() -> None:
    ds = make_hand_tool_dataset(random_state=0)
    splits = list(GroupKFold(n_splits=5).split(ds.X, ds.y, ds.groups))
    kinds = ("dfnn", "lstm") if GRID == "both" else (GRID,)
    print(
        f"\nfull grid: n_layers {LAYERS} x n_units {UNITS} x {kinds} x GroupKFold(5) x "
        f"{EPOCHS} epochs, {len(ds.X)} rows, one fit_pending(n_jobs=2) call per "
        "model, two cores"
    )
    rows = []
    for kind in kinds:
        start = time.perf_counter()
        models = []
        with collect_fits() as jobs:
            for layers in LAYERS:
                for units in UNITS:
                    for train, _ in splits:
                        model = make_study_pipeline(
                            kind,
                            n_layers=layers,
                            n_units=units,
                            max_epochs=EPOCHS,
                            random_state=0,
                        )
                        kwargs = (
                            {"model__groups": ds.groups[train]}
                            if kind == "lstm"
                            else {}
                        )
                        models.append(model.fit(ds.X[train], ds.y[train], **kwargs))
        collected = time.perf_counter() - start
        fit_pending(jobs, n_jobs=2)
        took = time.perf_counter() - start
        rows.append(
            {
                "model": kind,
                "networks": len(jobs),
                "collect s": f"{collected:.1f}",
                "total wall s": f"{took:.1f}",
                "s per network": f"{took / len(jobs):.2f}",
            }
        )
        print_table(rows[-1:], list(rows[-1]))
    total = sum(float(r["total wall s"]) for r in rows)
    print(
        f"grid total {total:.0f} s = {total / 60:.1f} min (target < 10 min on 2 cores: "
        f"{'met' if total < 600 else 'NOT met'})"
    )


def main() -> None:
    grid()  # first: it uses both cores, and pinning is for good
    pin_one_core()
    dfnn_step_split()
    stacking()
    lstm_stacking()


if __name__ == "__main__":
    main()
