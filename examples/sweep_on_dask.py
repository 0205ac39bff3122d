"""The architecture sweep (hidden layers l x units n) on a dask cluster.

handtool's ArchitectureSearchCV does the search (scikit-learn's search API,
every candidate and fold trained in one batch); with ``n_jobs=-1`` the batch
is cut into one chunk per worker thread, and joblib's dask backend sends the
chunks to the cluster's workers, which train and score them. Start a
cluster first, e.g.::

    dask scheduler                      # on one machine: tcp://HOST:8786
    dask worker tcp://HOST:8786         # on every machine with cores to give

then::

    python examples/sweep_on_dask.py --scheduler tcp://HOST:8786 --data data.npz

Without a cluster, ``--simulate`` starts a small local one and uses the
simulator's data::

    python examples/sweep_on_dask.py --simulate
"""

from __future__ import annotations

import argparse
import contextlib

import joblib
import numpy as np
import sklearn
from dask.distributed import Client, LocalCluster
from sklearn.model_selection import GroupKFold

from handtool.dataset import Dataset
from handtool.datasets import make_hand_tool_dataset
from handtool.estimators import make_study_pipeline
from handtool.model_selection import ArchitectureSearchCV, search_grid, study_scoring


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--scheduler", help="dask scheduler address, e.g. tcp://10.0.0.5:8786"
    )
    parser.add_argument("--data", help="a data set file from 'handtool align'")
    parser.add_argument(
        "--simulate", action="store_true", help="a local cluster and simulated data"
    )
    parser.add_argument("--model", choices=("dfnn", "lstm"), default="dfnn")
    parser.add_argument("--layers", type=int, nargs="+", default=[1, 2, 3, 4])
    parser.add_argument("--units", type=int, nargs="+", default=[10, 20, 40, 80])
    parser.add_argument("--epochs", type=int, default=60)
    parser.add_argument("--sessions", type=int, default=6, help="--simulate: sessions")
    parser.add_argument(
        "--seconds", type=float, default=56.0, help="--simulate: seconds per session"
    )
    args = parser.parse_args(argv)
    if not args.simulate and not args.scheduler:
        parser.error("give --scheduler ADDRESS (and --data), or --simulate")
    if args.data:
        data = Dataset.load(args.data)
    else:
        data = make_hand_tool_dataset(
            n_sessions=args.sessions, duration_s=args.seconds, random_state=0
        )

    with contextlib.ExitStack() as stack:
        if args.scheduler:
            client = stack.enter_context(Client(args.scheduler))
        else:
            cluster = stack.enter_context(
                LocalCluster(
                    n_workers=1,
                    threads_per_worker=2,
                    processes=False,
                    dashboard_address=None,
                )
            )
            client = stack.enter_context(Client(cluster))
        print(client)
        # Session ids reach the LSTM (and the scorers) through metadata routing.
        # The worker threads (processes=False) train their chunks side by side:
        # each runs with one torch thread and restores the setting after.
        stack.enter_context(sklearn.config_context(enable_metadata_routing=True))
        model = make_study_pipeline(args.model, max_epochs=args.epochs, random_state=0)
        search = ArchitectureSearchCV(
            model,
            {
                "regressor__model__n_layers": args.layers,
                "regressor__model__n_units": args.units,
            },
            scoring=study_scoring(),  # rmse, r2, batch predict and one-row step times
            refit=False,
            cv=GroupKFold(n_splits=min(3, data.n_sessions)),
            n_jobs=-1,
        )
        with joblib.parallel_config(backend="dask"):
            search.fit(data.X, data.y, groups=data.groups)

    for value, label in (("rmse", "mean RMSE (deg)"), ("step_us", "one-row step (us)")):
        layers, units, grid = search_grid(search, value)
        print(f"\n{args.model.upper()} {label}, rows l = {layers}, columns n = {units}")
        for l_value, row in zip(layers, grid, strict=True):
            print(f"  l={l_value:<3}" + "".join(f"{v:10.2f}" for v in row))
    layers, units, grid = search_grid(search, "rmse")
    i, j = np.unravel_index(np.nanargmin(grid), grid.shape)
    print(f"\nbest: l={layers[i]}, n={units[j]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
