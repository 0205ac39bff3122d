"""``handtool sweep``: the l x n architecture grid of the DFNN and LSTM."""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from ._common import (
    add_command,
    check_study_flags,
    progress,
    refuse_overwrite,
    status,
)
from ._train import (
    _data_arguments,
    check_data_arguments,
    get_data,
)

SWEEP_EXAMPLE = """\
handtool sweep --data data.npz --layers 1 2 3 4 --units 10 20 40 80 --cv 3 -o sweep.json
handtool sweep --scheduler tcp://10.0.0.5:8786 --n-jobs -1    # on a dask cluster
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    s = add_command(
        subparsers,
        "sweep",
        help="the l x n architecture grid of the DFNN and LSTM, on sessions",
        description=(
            "Train the networks for every hidden-layer count l and unit count n, "
            "cross-validated over the sessions (GroupKFold), every candidate and fold "
            "in one batch, and report the normalised MSE (mean and standard deviation "
            "over the folds) and the prediction time per sample (batch and real-time "
            "step) per cell. --n-jobs trains the batch's stacks in worker processes; "
            "--scheduler sends chunks of the batch to a dask cluster's workers."
        ),
        example=SWEEP_EXAMPLE,
    )
    _data_arguments(s)
    s.add_argument(
        "--models",
        nargs="+",
        default=["dfnn", "lstm"],
        choices=("dfnn", "lstm"),
        help="networks to sweep",
    )
    s.add_argument(
        "--layers",
        type=int,
        nargs="+",
        default=[1, 2, 3, 4],
        help="hidden layers l (default 1 2 3 4)",
    )
    s.add_argument(
        "--units",
        type=int,
        nargs="+",
        default=[10, 20, 40, 80],
        help="units n (default 10 20 40 80)",
    )
    s.add_argument(
        "--epochs", type=int, default=200, help="training epochs (default 200)"
    )
    s.add_argument(
        "--cv",
        type=int,
        default=5,
        help="GroupKFold folds over the sessions (default 5)",
    )
    s.add_argument(
        "--n-jobs",
        type=int,
        default=None,
        help=(
            "worker processes training the batch's stacks, or with --scheduler chunks "
            "sent to the dask workers (-1: every core / dask worker thread; default: "
            "all in this process, or -1 with --scheduler)"
        ),
    )
    s.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="dask scheduler, e.g. tcp://10.0.0.5:8786 ('local': a local cluster)",
    )
    s.add_argument(
        "-o", "--output", default="sweep.json", help="results file (default sweep.json)"
    )
    s.add_argument("--figure", help="also draw the sweep figure to this PNG")
    s.add_argument(
        "--overwrite",
        action="store_true",
        help="replace an existing results file or figure",
    )
    s.set_defaults(func=run_sweep)


# ---------------------------------------------------------------- sweep
@contextlib.contextmanager
def dask_backend(address: str | None) -> Iterator[Any]:
    """Run joblib's parallel work on a dask cluster (``None``: do nothing)."""
    if not address:
        yield None
        return
    try:
        import joblib
        from dask.distributed import Client, LocalCluster
    except ImportError as err:
        raise ImportError(
            "--scheduler needs dask.distributed; install handtool[dask] (pip install 'handtool[dask]')."
        ) from err
    with contextlib.ExitStack() as stack:
        if address == "local":
            cluster = stack.enter_context(
                LocalCluster(
                    n_workers=1,
                    threads_per_worker=2,
                    processes=False,
                    dashboard_address=None,
                )
            )
            client = stack.enter_context(Client(cluster))
        else:
            try:
                client = stack.enter_context(Client(address, timeout="10s"))
            except OSError as err:
                raise OSError(
                    f"--scheduler {address!r}: cannot reach the dask scheduler ({err}). Is it "
                    "running ('dask scheduler'), and is the address tcp://HOST:PORT?"
                ) from None
        status(f"dask: {client}")
        stack.enter_context(joblib.parallel_config(backend="dask"))
        yield client


def run_sweep(args: argparse.Namespace) -> int:
    from ..estimators import one_torch_thread
    from ..report import StudyConfig, study_arrays, sweep_architectures

    check_data_arguments(args)
    check_study_flags(args)
    refuse_overwrite("-o", args.output, args.overwrite)
    refuse_overwrite("--figure", args.figure, args.overwrite)
    n_jobs = -1 if args.scheduler and args.n_jobs is None else args.n_jobs
    config = StudyConfig(
        layers=args.layers,
        units=args.units,
        max_epochs=args.epochs,
        n_jobs=n_jobs,
        random_state=args.seed,
    )  # checks the sizes, before any work
    data = get_data(args)
    X, _ = study_arrays(data)
    results: dict[str, Any] = {
        "data": str(args.data or "simulator"),
        "cv": args.cv,
        "epochs": args.epochs,
    }
    bar = progress(total=len(args.models), desc="sweep", unit="grid")
    try:
        with dask_backend(args.scheduler), one_torch_thread():
            for name in args.models:
                results[name] = sweep_architectures(
                    X,
                    data.y,
                    data.groups,
                    model=name,
                    config=config,
                    cv=args.cv,
                    bar=bar,
                )
    finally:
        bar.close()
    for name in args.models:
        s = results[name]
        print(
            f"{name}: normalised MSE ± sd over {s['folds']} folds (rows l, columns n) "
            "/ step time per sample"
        )
        print("  l\\n " + "".join(f"{u:>26}" for u in s["units"]))
        for i, layers in enumerate(s["layers"]):
            print(
                f"  {layers:<4}"
                + "".join(
                    f"{s['nmse'][i][j]:>9.3f} ±{s['nmse_std'][i][j]:>6.3f} /{s['step_us'][i][j]:>5.1f}us"
                    for j in range(len(s["units"]))
                )
            )
        print(f"  best: l={s['best'][0]} n={s['best'][1]}")
    from ._common import write_json

    write_json(args.output, results)
    if args.figure:
        from ..report import sweep_figure

        both = {k: results[k] for k in args.models}
        if len(both) == 2:
            sweep_figure(both, Path(args.figure))
        else:
            status("--figure draws DFNN and LSTM side by side; sweep both to draw it")
    print(Path(args.output))
    return 0
