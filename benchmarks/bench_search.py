"""ArchitectureSearchCV against GridSearchCV: the same scores, and the time.

Both search one grid over the simulator's study data (six 56 s sessions,
about 10,000 rows) with GroupKFold over the sessions; GridSearchCV fits
every (candidate, fold) one after the other, ArchitectureSearchCV trains them
as one batch. Printed: each one's wall time and their ratio, and how close
the per-fold scores are (the largest relative difference of any candidate's
any fold's RMSE). Both run side by side in this process, one torch thread.

Environment: ``HANDTOOL_BENCH_EPOCHS`` (default 200), ``HANDTOOL_BENCH_MODEL``
(``dfnn`` or ``lstm``, default dfnn), ``HANDTOOL_BENCH_FOLDS`` (default 5),
``HANDTOOL_BENCH_GRID`` (``small``: 2 x 2, default; ``full``: 4 x 4), and
``HANDTOOL_BENCH_GRIDSEARCH=0`` to time the batched search alone.
"""

from __future__ import annotations

import os
import time

import numpy as np

from benchmarks._util import pin_one_core, print_table


def main() -> None:
    import sklearn
    from sklearn.model_selection import GridSearchCV, GroupKFold

    from handtool.estimators import make_study_pipeline, one_torch_thread
    from handtool.model_selection import ArchitectureSearchCV, SessionScorer
    from handtool.report import study_arrays, study_dataset

    pin_one_core()
    epochs = int(os.environ.get("HANDTOOL_BENCH_EPOCHS", "200"))
    name = os.environ.get("HANDTOOL_BENCH_MODEL", "dfnn")
    folds = int(os.environ.get("HANDTOOL_BENCH_FOLDS", "5"))
    full = os.environ.get("HANDTOOL_BENCH_GRID", "small") == "full"
    with_grid = os.environ.get("HANDTOOL_BENCH_GRIDSEARCH", "1") != "0"
    layers, units = ([1, 2, 3, 4], [10, 20, 40, 80]) if full else ([1, 2], [10, 20])
    data = study_dataset(random_state=0)
    X, _ = study_arrays(data)
    grid = {"regressor__model__n_layers": layers, "regressor__model__n_units": units}
    print(
        f"{name.upper()} {len(layers)} x {len(units)} grid, GroupKFold({folds}), "
        f"{epochs} epochs, {len(X):,} rows of {data.n_sessions} sessions"
    )
    rows, scores = [], {}
    searches = [("ArchitectureSearchCV", ArchitectureSearchCV)]
    if with_grid:
        searches.append(("GridSearchCV", GridSearchCV))
    with sklearn.config_context(enable_metadata_routing=True), one_torch_thread():
        for label, cls in searches:
            model = make_study_pipeline(name, max_epochs=epochs, random_state=0)
            search = cls(
                model,
                grid,
                scoring={"rmse": SessionScorer("neg_root_mean_squared_error")},
                refit=False,
                cv=GroupKFold(folds),
            )
            start = time.perf_counter()
            search.fit(X, data.y, groups=data.groups)
            wall = time.perf_counter() - start
            scores[label] = np.array(
                [search.cv_results_[f"split{k}_test_rmse"] for k in range(folds)]
            )
            n_fits = len(search.cv_results_["params"]) * folds
            rows.append(
                {
                    "search": label,
                    "fits": n_fits,
                    "wall s": f"{wall:.1f}",
                    "s per fit": f"{wall / n_fits:.2f}",
                }
            )
    print_table(rows, ["search", "fits", "wall s", "s per fit"])
    if with_grid:
        ratio = float(rows[1]["wall s"]) / float(rows[0]["wall s"])
        a, b = scores["ArchitectureSearchCV"], scores["GridSearchCV"]
        rel = np.abs(a / b - 1)
        print(f"GridSearchCV / ArchitectureSearchCV wall time: {ratio:.2f}x")
        print(
            f"per-fold RMSE, batched against separate fits: largest relative "
            f"difference {rel.max():.2e}, median {np.median(rel):.2e}"
        )


if __name__ == "__main__":
    main()
