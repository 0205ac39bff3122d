"""Train and compare models with GridSearchCV, scored on held-out sessions.

The study's pipeline (standardised joint angles -> model -> standardised
targets) with the model as a grid parameter: the DFNN at two sizes, a
decision tree and a linear model compete in one GridSearchCV with
GroupKFold over sessions (never a random split of a time series). The best
is then scored on sessions it never saw, as the study's Table 1.

On recorded data (``handtool align s*.mcap -o data.npz``)::

    python examples/compare_models.py --data data.npz

On the simulator::

    python examples/compare_models.py --simulate --sessions 6 --seconds 56
"""

from __future__ import annotations

import argparse

import numpy as np
from sklearn.linear_model import Ridge
from sklearn.model_selection import GridSearchCV, GroupKFold
from sklearn.tree import DecisionTreeRegressor

from handtool.dataset import Dataset
from handtool.datasets import make_hand_tool_dataset
from handtool.estimators import DFNNRegressor, make_study_pipeline
from handtool.metrics import regression_report
from handtool.model_selection import study_scoring


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--data", help="a data set file from 'handtool align'")
    parser.add_argument("--simulate", action="store_true", help="use the simulator")
    parser.add_argument("--sessions", type=int, default=6, help="--simulate: sessions")
    parser.add_argument(
        "--seconds", type=float, default=56.0, help="--simulate: seconds per session"
    )
    parser.add_argument("--epochs", type=int, default=100, help="DFNN training epochs")
    parser.add_argument("--n-jobs", type=int, default=None)
    args = parser.parse_args(argv)
    if args.data:
        data = Dataset.load(args.data)
    elif args.simulate:
        data = make_hand_tool_dataset(
            n_sessions=args.sessions, duration_s=args.seconds, random_state=0
        )
    else:
        parser.error("give --data FILE or --simulate")
    if data.X.shape[1] != 15:
        parser.error(
            "this example expects joint angles (handtool align --representation angles)"
        )
    # The networks fit and predict with one torch thread (faster for small nets)
    # and leave the caller's setting alone: nothing to set here.

    # Hold out the last session for the final score; search on the others.
    test = data.groups == data.groups.max()
    X, y, groups = data.X[~test], data.y[~test], data.groups[~test]
    dfnn = DFNNRegressor(max_epochs=args.epochs, batch_size=64, lr=3e-3, random_state=0)
    grid = [
        {"regressor__model": [dfnn], "regressor__model__n_units": [10, 20]},
        {
            "regressor__model": [
                DecisionTreeRegressor(min_samples_leaf=5, random_state=0)
            ]
        },
        {"regressor__model": [Ridge(alpha=1.0)]},
    ]
    search = GridSearchCV(
        make_study_pipeline("dfnn"),
        grid,
        scoring=study_scoring(step_time=False),  # rmse (deg), r2, predict time
        refit="rmse",
        cv=GroupKFold(n_splits=min(3, len(np.unique(groups)))),
        n_jobs=args.n_jobs,
    ).fit(X, y, groups=groups)

    res = search.cv_results_  # scores are negated errors and times: greater is better
    print(
        f"{'candidate':<32} {'RMSE (deg)':>10} {'r2':>6} {'predict us':>10} {'fit s':>6}"
    )
    for i in np.argsort(-res["mean_test_rmse"]):
        params = res["params"][i]
        name = type(params["regressor__model"]).__name__
        name += "".join(f" n={v}" for k, v in params.items() if k.endswith("n_units"))
        print(
            f"{name:<32} {-res['mean_test_rmse'][i]:10.2f} {res['mean_test_r2'][i]:6.2f} "
            f"{-res['mean_test_predict_us'][i]:10.1f} {res['mean_fit_time'][i]:6.1f}"
        )
    best = search.best_estimator_
    print(
        f"\nbest: {search.best_params_['regressor__model']!r}; on held-out session "
        f"{data.session_names[data.groups.max()]}:"
    )
    print(
        regression_report(
            data.y[test],
            best.predict(data.X[test]),
            target_names=list(data.target_names),
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
