"""``handtool evaluate``: a trained model's scores on a data set (Table 1)."""

from __future__ import annotations

import argparse
from typing import Any

from ._common import (
    add_command,
    load_model,
    model_arguments,
    refuse_overwrite,
    status,
)
from ._train import (
    _data_arguments,
    check_data_arguments,
    get_data,
    session_digests,
)

EVALUATE_EXAMPLE = """\
handtool evaluate dfnn.handtool --data held_out.npz
handtool evaluate dfnn.handtool               # on freshly simulated sessions
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    e = add_command(
        subparsers,
        "evaluate",
        help="score a trained model on a data set (Table 1)",
        description=(
            "Score a model written by 'handtool train' on a data set: per-output RMSE "
            "(degrees, wrap-aware), r2 and prediction time per sample, as the study's "
            "Table 1, plus the real-time stepper's one-row latency."
        ),
        example=EVALUATE_EXAMPLE,
    )
    model_arguments(e)
    _data_arguments(e)
    e.set_defaults(sim_sessions=2, seed=1)
    e.add_argument(
        "--json", dest="json_out", help="also write the scores to this JSON file"
    )
    e.add_argument(
        "--overwrite", action="store_true", help="replace an existing --json file"
    )
    e.set_defaults(func=run_evaluate)


def run_evaluate(args: argparse.Namespace) -> int:
    from ..report import score, step_time_us, study_arrays, timed_predict

    check_data_arguments(args)
    refuse_overwrite("--json", args.json_out, args.overwrite)
    model, card = load_model(args)
    data = get_data(args)
    X, _ = study_arrays(data)
    seen = _training_sessions_in(card, X, data)
    if seen:
        print(_seen_warning(seen, card))
    status(
        f"evaluating {card.get('estimator', card.get('model_class', 'model'))} on {len(X):,} rows of {data.n_sessions} sessions"
    )
    from ..metrics import regression_report

    pred, per_row = timed_predict(model, X, data.groups)
    print(
        regression_report(
            data.y,
            pred,
            target_names=list(data.target_names),
            predict_time=per_row / 1e6,
        )
    )
    step = step_time_us(model, X)
    print(
        f"batch predict {per_row:.1f} us per sample; real-time step {step:.1f} us per sample"
    )
    if args.json_out:
        from ._common import write_json

        result = {**score(data.y, pred), "predict_us": per_row, "step_us": step}
        write_json(
            args.json_out,
            {
                "model": str(args.model),
                "target_names": list(data.target_names),
                "training_sessions_in_data": seen,
                **result,
            },
        )
    return 0


def _training_sessions_in(card: dict[str, Any], X: Any, data: Any) -> list[str]:
    """The data's sessions the model was trained on: same rows, or same name."""
    digests = card.get("train_session_digests")
    names = [str(n) for n in data.session_names]
    if digests:
        here = session_digests(X, data.groups, names)
        known = set(digests.values())
        return [n for n, d in here.items() if d in known]
    trained = {str(n) for n in card.get("train_sessions") or ()}
    return [n for n in names if n in trained]


def _seen_warning(seen: list[str], card: dict[str, Any]) -> str:
    line = "!" * 78
    return (
        f"{line}\nWARNING: the data include {len(seen)} of the model's training "
        f"sessions ({', '.join(seen)}); scores on them flatter the model. Evaluate "
        "on sessions it was not trained on ('handtool train --test-sessions N' "
        "holds some out; 'handtool model show MODEL' lists its training "
        f"sessions).\n{line}"
    )
