"""``handtool demo``: the smallest honest end-to-end run on simulated data."""

from __future__ import annotations

import argparse
import time

import numpy as np

EXAMPLE = """example:
  handtool demo --sessions 6 --duration 60
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "demo",
        help="simulate surgeons, train models, print the study's Table 1",
        description=(
            "Simulate surgery sessions, train models on some sessions, and score them "
            "on sessions they never saw, printing a table like the study's Table 1."
        ),
        epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--sessions", type=int, default=6, help="simulated sessions (default 6)"
    )
    p.add_argument(
        "--duration", type=float, default=60.0, help="seconds per session (default 60)"
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.set_defaults(func=run)


def _models(seed: int) -> dict[str, object]:
    from sklearn.compose import TransformedTargetRegressor
    from sklearn.linear_model import Ridge
    from sklearn.neural_network import MLPRegressor
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.tree import DecisionTreeRegressor

    def scaled(reg):
        return TransformedTargetRegressor(
            regressor=make_pipeline(StandardScaler(), reg), transformer=StandardScaler()
        )

    return {
        "MLP 2x20": scaled(
            MLPRegressor(hidden_layer_sizes=(20, 20), max_iter=300, random_state=seed)
        ),
        "tree": scaled(DecisionTreeRegressor(min_samples_leaf=5, random_state=seed)),
        "linear": scaled(Ridge(alpha=1.0)),
    }


def run(args: argparse.Namespace) -> int:
    from ..datasets import make_hand_tool_dataset
    from ..metrics import regression_report

    if args.sessions < 2:
        raise ValueError(
            f"--sessions {args.sessions!r}: need at least 2 sessions to hold one out."
        )
    print(f"simulating {args.sessions} sessions of {args.duration:g} s ...", flush=True)
    data = make_hand_tool_dataset(
        n_sessions=args.sessions, duration_s=args.duration, random_state=args.seed
    )
    sessions = np.unique(data.groups)
    test_sessions = sessions[-max(1, len(sessions) // 3) :]
    test = np.isin(data.groups, test_sessions)
    X_train, y_train, X_test, y_test = (
        data.X[~test],
        data.y[~test],
        data.X[test],
        data.y[test],
    )
    print(
        f"{len(X_train)} training rows, {len(X_test)} rows from held-out sessions {test_sessions.tolist()}"
    )

    preds, train_preds, times = {}, {}, {}
    for name, model in _models(args.seed).items():
        t0 = time.perf_counter()
        model.fit(X_train, y_train)
        print(f"  fitted {name} in {time.perf_counter() - t0:.1f} s", flush=True)
        train_preds[name] = model.predict(X_train)
        t0 = time.perf_counter()
        preds[name] = model.predict(X_test)
        times[name] = (time.perf_counter() - t0) / len(X_test)
    print()
    print(
        regression_report(
            y_test,
            preds,
            target_names=list(data.target_names),
            y_train=y_train,
            y_train_pred=train_preds,
            predict_time=times,
        )
    )
    return 0
