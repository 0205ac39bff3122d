"""``handtool train``: a model from a data set (and what ``evaluate`` and ``sweep`` share)."""

from __future__ import annotations

import argparse
import json
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from ._common import (
    add_command,
    at_least,
    load_dataset,
    load_model,
    progress,
    refuse_overwrite,
    save_model,
    status,
)

TRAIN_EXAMPLE = """\
handtool train --data data.npz --model dfnn --layers 2 --units 20 --epochs 200 -o dfnn.handtool
handtool train --config train.toml          # the same from a file (flags override it)
handtool train --model lstm --epochs 30 --test-sessions 1 -o lstm.handtool   # simulated data
handtool train --init dfnn.handtool --data new_surgeon.npz -o dfnn-new.handtool  # fine-tune

train.toml:
  model = "dfnn"            # dfnn, lstm, tree, svr, linear, mlp
  data = "data.npz"         # leave out for the simulator
  output = "dfnn.handtool"
  select = 5                # optional: keep the 5 most important joints
  [params]                  # the estimator's constructor parameters
  n_layers = 2
  n_units = 20
  max_epochs = 200
"""


def _data_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--data",
        help="a data set file (.npz or --csv from 'handtool align'); default: the simulator",
    )
    p.add_argument(
        "--sim-sessions",
        type=int,
        default=6,
        help="without --data: simulated sessions (default 6)",
    )
    p.add_argument(
        "--sim-seconds",
        type=float,
        default=56.0,
        help="without --data: seconds per session (default 56)",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(
        subparsers,
        "train",
        help="train a model (DFNN, LSTM or a baseline) and write the fitted Pipeline",
        description=(
            "Train the study's pipeline (standardised joint angles -> model -> "
            "standardised targets) on a data set and write it, with what it was "
            "trained on, to a file for 'handtool evaluate' and 'handtool teleop'. "
            "Settings come from a TOML/JSON config file, flags, or both (flags win). "
            "Quaternion data sets are turned into joint angles with each session's "
            "static pose."
        ),
        example=TRAIN_EXAMPLE,
    )
    p.add_argument(
        "--config",
        help="TOML or JSON file with model, data, output, select, pca, params",
    )
    p.add_argument(
        "--model", help="dfnn, lstm, tree, svr, linear or mlp (default dfnn)"
    )
    p.add_argument(
        "--init",
        metavar="MODEL",
        help=(
            "fine-tune this trained DFNN/LSTM model file on the data (e.g. a short "
            "recording of a new surgeon) instead of training a new network: its "
            "scalers are kept, its network trains on from its weights (a fifth of "
            "the rows held out for early stopping unless --param says otherwise)"
        ),
    )
    p.add_argument(
        "--trust-pickle",
        action="store_true",
        help="with --init: load an old pickle/joblib model file (only one you trust)",
    )
    p.add_argument(
        "--trust-type",
        action="append",
        default=[],
        metavar="TYPE",
        help="with --init: allow this type (module.Class) in the model file",
    )
    _data_arguments(p)
    p.add_argument("--layers", type=int, help="hidden layers l (networks)")
    p.add_argument("--units", type=int, help="units per layer n (networks)")
    p.add_argument("--epochs", type=int, help="training epochs (networks)")
    p.add_argument("--lr", type=float, help="learning rate (networks)")
    p.add_argument("--batch-size", type=int, help="mini-batch size (networks)")
    p.add_argument("--select", type=int, help="keep the k most important joints")
    p.add_argument("--pca", type=int, help="reduce to this many principal components")
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="any constructor parameter, value as JSON (repeatable)",
    )
    p.add_argument(
        "--test-sessions",
        type=int,
        default=0,
        help="hold out the last N sessions and report Table 1 on them",
    )
    p.add_argument(
        "-o", "--output", help="model file to write (default model.handtool)"
    )
    p.add_argument(
        "--overwrite", action="store_true", help="replace an existing output file"
    )
    p.add_argument(
        "--notes", help="free-form notes for the model card ('handtool model show')"
    )
    p.add_argument(
        "--verbose", action="store_true", help="print the networks' per-epoch losses"
    )
    p.set_defaults(func=run_train)


# ---------------------------------------------------------------- data
def check_data_arguments(args: argparse.Namespace) -> None:
    """The simulator's sizes, checked before any work starts."""
    at_least("--sim-sessions", args.sim_sessions, 1)
    if args.sim_seconds is not None and not args.sim_seconds > 0:
        raise ValueError(f"--sim-seconds {args.sim_seconds!r} must be > 0.")


def get_data(args: argparse.Namespace, data: str | None = None) -> Any:
    """The data set named by --data (or the config), else simulated sessions."""
    path = data or getattr(args, "data", None)
    if path:
        return load_dataset(path)
    from ..datasets import make_hand_tool_dataset

    status(
        f"no --data: simulating {args.sim_sessions} sessions of {args.sim_seconds:g} s (seed {args.seed})"
    )
    return make_hand_tool_dataset(
        n_sessions=args.sim_sessions,
        duration_s=args.sim_seconds,
        random_state=args.seed,
    )


def _config_file(path: str | None) -> dict[str, Any]:
    if not path:
        return {}
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as err:
        raise FileNotFoundError(f"--config {path!r}: {err.strerror or err}.") from None
    try:
        data = json.loads(text) if p.suffix == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as err:
        raise ValueError(
            f"--config {path!r} is not valid {'JSON' if p.suffix == '.json' else 'TOML'}: {err}"
        ) from None
    known = {
        "model",
        "data",
        "output",
        "select",
        "pca",
        "params",
        "encode_angles",
        "test_sessions",
    }
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(
            f"--config {path!r} has unknown keys {unknown!r}; known: {sorted(known)!r}."
        )
    return data


def _check_model_params(estimator: Any) -> None:
    """Refuse a bad parameter value before the data are read and training starts.

    The estimators check their values when they fit; without this a bad
    ``--param`` would surface only after the data were loaded and the
    progress line had said "done".
    """
    validate = getattr(estimator, "_validate_params", None)
    if validate is None:
        return
    try:
        validate()
    except (TypeError, ValueError) as err:
        raise ValueError(
            f"a model parameter (--param, or the config's [params]) is invalid: {err}"
        ) from err


def _param(item: str) -> tuple[str, Any]:
    key, sep, value = item.partition("=")
    if not sep or not key:
        raise ValueError(
            f"--param {item!r}: write KEY=VALUE, e.g. --param dropout=0.1."
        )
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


_NETWORK_FLAGS = (
    ("layers", "n_layers"),
    ("units", "n_units"),
    ("epochs", "max_epochs"),
    ("lr", "lr"),
    ("batch_size", "batch_size"),
)


def _check_train_arguments(args: argparse.Namespace, name: str) -> None:
    """Counts and network-only flags, before any data are loaded or simulated."""
    from ..estimators import ESTIMATORS

    if name not in ESTIMATORS:
        raise ValueError(
            f"--model {name!r} is not a model handtool trains; use one of {list(ESTIMATORS)!r}."
        )
    check_data_arguments(args)
    for flag in ("layers", "units", "epochs", "batch_size", "select", "pca"):
        at_least(f"--{flag.replace('_', '-')}", getattr(args, flag), 1)
    at_least(
        "--test-sessions", args.test_sessions, 0, "the number of sessions to hold out"
    )
    if args.lr is not None and not args.lr > 0:
        raise ValueError(f"--lr {args.lr!r} must be > 0.")
    if name not in ("dfnn", "lstm"):
        given = [
            f"--{flag.replace('_', '-')}"
            for flag, _ in _NETWORK_FLAGS
            if getattr(args, flag) is not None
        ]
        if given:
            raise ValueError(
                f"{', '.join(given)} {'is' if len(given) == 1 else 'are'} for the "
                f"networks (--model dfnn or lstm), not for --model {name}; give its "
                "constructor parameters with --param KEY=VALUE."
            )


# ---------------------------------------------------------------- train
def run_train(args: argparse.Namespace) -> int:
    from ..estimators import (
        final_estimator,
        fit_progress,
        make_study_pipeline,
        one_torch_thread,
    )
    from ..report import fit_model, study_arrays

    conf = _config_file(args.config)
    base, base_card = None, None
    if args.init:
        base, base_card = _init_model(args, conf)
        name = str(base_card.get("estimator"))
    else:
        name = args.model or conf.get("model", "dfnn")
    _check_train_arguments(args, name)
    params = dict(conf.get("params", {}))
    for flag, key in _NETWORK_FLAGS:
        value = getattr(args, flag)
        if value is not None:
            params[key] = value
    params.update(dict(_param(p) for p in args.param))
    if args.verbose and name in ("dfnn", "lstm"):
        params.setdefault("verbose", 1)
    select = args.select if args.select is not None else conf.get("select")
    pca = args.pca if args.pca is not None else conf.get("pca")
    output = args.output or conf.get("output", "model.handtool")
    refuse_overwrite(
        "-o" if args.output else "the config's output", output, args.overwrite
    )
    n_test = args.test_sessions or int(conf.get("test_sessions", 0))
    at_least("test_sessions", n_test, 0, "the number of sessions to hold out")
    # The model first: a bad parameter is an error before the data are read.
    if base is not None:
        from ..report import FINE_TUNE_PARAMS

        params = {**FINE_TUNE_PARAMS, **params}
        model = base
        final_estimator(base).set_params(**params)  # checked, not yet used
    else:
        model = make_study_pipeline(
            name,
            select=select,
            pca=pca,
            encode_angles=conf.get("encode_angles"),
            random_state=args.seed,
            **params,
        )
    _check_model_params(final_estimator(model))
    data = get_data(args, conf.get("data"))
    X, feature_names = study_arrays(data)
    if base_card is not None:
        _check_init_features(args.init, base_card, list(feature_names))
    sessions = np.unique(data.groups)
    if n_test and n_test >= len(sessions):
        raise ValueError(
            f"--test-sessions {n_test} leaves nothing to train on; the data have {len(sessions)} sessions."
        )
    test = (
        np.isin(data.groups, sessions[len(sessions) - n_test :])
        if n_test
        else np.zeros(len(X), bool)
    )
    Xtr, ytr, gtr = X[~test], data.y[~test], data.groups[~test]
    from ..metrics import check_data

    check_data(
        Xtr,
        ytr,
        groups=gtr,
        target_names=list(data.target_names),
        session_names=list(data.session_names),
        what="training data",
    )
    doing = f"fine-tuning {args.init}" if base is not None else f"training {name}"
    status(
        f"{doing} on {len(Xtr):,} rows of {len(np.unique(gtr))} sessions ({', '.join(f'{k}={v}' for k, v in params.items()) or 'defaults'})"
    )
    start = time.perf_counter()
    network = name in ("dfnn", "lstm")
    bar = progress(
        total=final_estimator(model).max_epochs if network else None,
        desc=f"training {name}",
        unit="epoch" if network else "fit",
    )

    def epoch_done(est: Any, epoch: int, total: int, loss: float) -> None:
        bar.update(1)
        bar.set_postfix_str(f"epoch {epoch}/{total}, loss {loss:.4g}")

    try:
        with one_torch_thread(), fit_progress(epoch_done):
            if base is not None:
                from ..report import fine_tune

                model = fine_tune(base, Xtr, ytr, gtr, **params)
            else:
                fit_model(model, Xtr, ytr, gtr)
        if not network:
            bar.update(1)
    finally:
        bar.close()
    fit_s = time.perf_counter() - start
    status(f"trained in {fit_s:.1f} s")
    scores = None
    if n_test:
        table, scores = _table(
            model,
            X[test],
            data.y[test],
            data.groups[test],
            data.target_names,
            (Xtr, ytr, gtr),
        )
        print(table)
        scores["sessions"] = [
            data.session_names[g] for g in np.unique(data.groups[test])
        ]
    card = {
        "estimator": name,
        "params": params,
        "select": select,
        "pca": pca,
        "representation": "joint_angles",
        "hand_model": data.meta.get("hand_model"),
        "feature_names": list(feature_names),
        "target_names": list(data.target_names),
        "target_units": ["deg"] * len(data.target_names),
        "train_sessions": [data.session_names[g] for g in np.unique(gtr)],
        "train_session_digests": session_digests(Xtr, gtr, data.session_names),
        "train_rows": len(Xtr),
        "fit_s": fit_s,
        "data": str(conf.get("data") or args.data or "simulator"),
        "held_out_scores": scores,
        "notes": args.notes or "",
    }
    if base_card is not None:
        card["select"], card["pca"] = base_card.get("select"), base_card.get("pca")
        card["fine_tuned_from"] = _provenance(args.init, base_card)
    path = save_model(model, output, card, overwrite=args.overwrite)
    print(path)
    return 0


def _init_model(
    args: argparse.Namespace, conf: dict[str, Any]
) -> tuple[Any, dict[str, Any]]:
    """The model ``--init`` names, loaded safely, and its card; checked for fine-tuning."""
    for flag, given in (
        ("--model", args.model or conf.get("model")),
        ("--layers", args.layers),
        ("--units", args.units),
        ("--select", args.select if args.select is not None else conf.get("select")),
        ("--pca", args.pca if args.pca is not None else conf.get("pca")),
    ):
        if given is not None:
            raise ValueError(
                f"{flag} does not go with --init: fine-tuning keeps the model's "
                "architecture and inputs; drop it, or train a new model without --init."
            )
    model, card = load_model(
        argparse.Namespace(
            model=args.init, trust_pickle=args.trust_pickle, trust_type=args.trust_type
        )
    )
    name = card.get("estimator")
    if name not in ("dfnn", "lstm") or not hasattr(model, "transformer_"):
        raise ValueError(
            f"--init {args.init!r} is a {name or type(model).__name__} model; only a "
            "DFNN or LSTM trained by 'handtool train' can be fine-tuned."
        )
    return model, card


def _check_init_features(path: str, card: dict[str, Any], names: list[str]) -> None:
    expected = card.get("feature_names")
    if expected is not None and list(expected) != names:
        raise ValueError(
            f"--init {path!r} was trained on the inputs {list(expected)!r}; the data "
            f"have {names!r}. Fine-tune on data with the same joints."
        )


def _provenance(path: str, card: dict[str, Any]) -> dict[str, Any]:
    """What the fine-tuned model's card says about the model it started from."""
    import hashlib

    digest = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    return {
        "file": str(path),
        "sha256": digest,
        "estimator": card.get("estimator"),
        "params": card.get("params"),
        "train_sessions": card.get("train_sessions"),
        "train_rows": card.get("train_rows"),
        "data": card.get("data"),
    }


def session_digests(X: Any, groups: Any, names: Any) -> dict[str, str]:
    """A short content hash of each session's rows: the same rows, the same hash.

    ``evaluate`` compares them to tell whether its data include the model's
    training sessions, whatever the sessions are called.
    """
    import hashlib

    out = {}
    for g in np.unique(groups):
        rows = np.ascontiguousarray(X[groups == g], dtype=np.float64)
        out[str(names[g])] = hashlib.sha256(rows.tobytes()).hexdigest()[:16]
    return out


def _table(
    model: Any,
    X: Any,
    y: Any,
    groups: Any,
    names: Any,
    train: tuple[Any, Any, Any] | None = None,
) -> tuple[str, dict[str, Any]]:
    """Table 1 of one model on (X, y), optionally with the train r2, and its scores."""
    from ..metrics import regression_report
    from ..report import predict_model, score, timed_predict

    pred, per_row = timed_predict(model, X, groups)
    kwargs: dict[str, Any] = {}
    if train is not None:
        Xtr, ytr, gtr = train
        kwargs = {"y_train": ytr, "y_train_pred": predict_model(model, Xtr, gtr)}
    table = str(
        regression_report(
            y, pred, target_names=list(names), predict_time=per_row / 1e6, **kwargs
        )
    )
    return table, {**score(y, pred), "predict_us": per_row}


# ------------------------------------------------------------- evaluate
