"""run_study: the study's analyses on one data set, as plain results."""

from __future__ import annotations

import functools
import json
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._json import json_default
from ..dataset import Dataset
from ._arrays import study_arrays
from ._config import StudyConfig
from ._models import (
    LABELS,
    build_model,
    fit_model,
    predict_model,
    random_windows,
    score,
    sequence_length,
    step_time_us,
    timed_predict,
)
from ._new_surgeon import new_surgeon_study
from ._sweep import sweep_architectures

__all__ = ["StudyResults", "run_study"]


@dataclass
class StudyResults:
    """Everything :func:`run_study` found, as plain data (and the fitted models).

    Attributes
    ----------
    config : StudyConfig
    data : dict
        Rows, sessions, which sessions trained / validated / tested, source.
    sweep : dict
        Per network (``"dfnn"``, ``"lstm"``): ``layers``, ``units`` and
        (layers x units) grids ``nmse`` (mean over the folds), ``nmse_std``
        (its standard deviation over the folds), ``nmse_folds`` (per fold),
        ``predict_us`` (batch prediction per row), ``step_us`` (real-time
        step) and ``fit_s``; ``best`` is the (l, n) of the lowest mean
        cross-validated error.
    table : dict
        Table 1: per model, per-output ``rmse`` and ``r2_test``, ``r2_train``,
        ``nmse``, ``predict_us``, ``step_us``, ``fit_s`` (held-out sessions).
    table_text : str
        Table 1 as :func:`handtool.metrics.regression_report` prints it.
    noise_floor : dict or None
        RMSE of the measured targets against the simulator's truth, where
        the data set has it: no model can do better on average.
    importance : dict
        ``feature_names``, ``target_names``, the (outputs x joints) matrices
        ``mdi`` and ``permutation``, and each method's ``top`` joints.
    reduced : dict
        Per input variant (``"all joints"``, ``"top joints"``,
        ``"principal components"``), per network, the held-out scores.
    stretch : dict
        A stretch of one held-out session: ``t``, ``measured``, ``truth``
        (or None) and each network's prediction.
    splits : dict
        Per model, scores on the study's random split (``"random"``) and on
        held-out sessions (``"session"``); the LSTM's random split is of
        windows of consecutive rows (``"note"`` says how).
    new_surgeon : dict or None
        The DFNN on a surgeon the data do not have, against seconds of
        their data: fine-tuned and trained afresh
        (:func:`~handtool.report.new_surgeon_study`); None where it was
        not run (``note`` says why in ``data``).
    timings : dict of str to float
        Seconds spent in each part.
    models : dict
        The fitted Table 1 models (not saved by :func:`write_report`).

    Examples
    --------
    >>> results = StudyResults(config=StudyConfig.quick())
    >>> results.table["linear"] = {"rmse": [1.0, 2.0, 3.0, 0.5]}
    >>> import json
    >>> json.loads(results.to_json())["table"]["linear"]["rmse"]
    [1.0, 2.0, 3.0, 0.5]
    """

    config: StudyConfig
    data: dict[str, Any] = field(default_factory=dict)
    sweep: dict[str, Any] = field(default_factory=dict)
    table: dict[str, Any] = field(default_factory=dict)
    table_text: str = ""
    noise_floor: dict[str, Any] | None = None
    importance: dict[str, Any] = field(default_factory=dict)
    reduced: dict[str, Any] = field(default_factory=dict)
    stretch: dict[str, Any] = field(default_factory=dict)
    splits: dict[str, Any] = field(default_factory=dict)
    new_surgeon: dict[str, Any] | None = None
    timings: dict[str, float] = field(default_factory=dict)
    models: dict[str, Any] = field(default_factory=dict, repr=False)

    def to_json(self) -> str:
        """The results (less the fitted models) as JSON text."""
        data = {
            "config": self.config.as_dict(),
            "data": self.data,
            "sweep": self.sweep,
            "table": self.table,
            "noise_floor": self.noise_floor,
            "importance": self.importance,
            "reduced": self.reduced,
            "stretch": self.stretch,
            "splits": self.splits,
            "new_surgeon": self.new_surgeon,
            "timings": self.timings,
        }
        return json.dumps(data, indent=1, default=json_default)


# ----------------------------------------------------------------- inputs
def _pick_sessions(
    dataset: Dataset, test_sessions: Sequence[int | str] | None, n_test: int
) -> NDArray[np.int64]:
    present = np.unique(dataset.groups)
    names = dataset.session_names
    if test_sessions is None:
        if len(present) < n_test + 2:
            raise ValueError(
                f"the data set has {len(present)} session(s); the study needs at least "
                f"{n_test + 2}: {n_test} to test and two to train on (the architecture "
                "is chosen by cross-validation over the training sessions). Record or simulate more sessions, or lower "
                "n_test_sessions."
            )
        # Spread over the session order rather than the last n: with a few
        # surgeons, or days, the last sessions are often all one surgeon's, and
        # the test would then measure a new surgeon, not a new session.
        at = np.round(np.linspace(1, len(present) - 1, n_test)).astype(int)
        return present[np.unique(at)]
    chosen = []
    for s in test_sessions:
        if isinstance(s, str):
            if s not in names:
                raise ValueError(
                    f"test session {s!r} is not in the data set; sessions: {list(names)!r}."
                )
            chosen.append(names.index(s))
        else:
            chosen.append(int(s))
    chosen_arr = np.array(sorted(set(chosen)), dtype=np.int64)
    missing = np.setdiff1d(chosen_arr, present)
    if missing.size:
        raise ValueError(
            f"test sessions {missing.tolist()!r} have no rows in the data set."
        )
    if len(present) - len(chosen_arr) < 2:
        raise ValueError(
            f"test_sessions={list(test_sessions)!r} leaves {len(present) - len(chosen_arr)} "
            "session(s) to train on; the study needs at least 2 (the architecture is "
            "chosen by cross-validation over them)."
        )
    return chosen_arr


# -------------------------------------------------------------- the study
def _quiet_convergence(func: Callable[..., Any]) -> Callable[..., Any]:
    """Silence scikit-learn's ConvergenceWarning: the config sets the iterations."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        from sklearn.exceptions import ConvergenceWarning

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", category=ConvergenceWarning)
            return func(*args, **kwargs)

    return wrapper


@_quiet_convergence
def run_study(
    dataset: Dataset,
    *,
    config: StudyConfig | None = None,
    test_sessions: Sequence[int | str] | None = None,
    progress: bool | Callable[..., Any] = True,
    log: Callable[[str], object] | None = None,
) -> StudyResults:
    """Run the study's analyses on a data set.

    1. **Architecture sweep**: DFNN and LSTM over ``layers`` x ``units``,
       by grouped cross-validation over the training sessions
       (``GroupKFold(cv_folds)``, every candidate and fold trained in one
       batch by :class:`~handtool.model_selection.ArchitectureSearchCV`):
       normalised MSE (mean and spread over the folds), batch prediction and
       one-row step time.
    2. **Table 1**: DFNN and LSTM at their best (l, n) and the baselines,
       trained on every training session, scored on the held-out ones. The
       final networks (Table 1's, the reduced-input ones, the random
       split's) train together in one batch
       (:func:`handtool.estimators.collect_fits`); a network's ``fit_s`` is
       its own preprocessing plus an equal share of the batch.
    3. **Joint importance** per output: the study's tree MDI, and
       permutation importance on held-out sessions.
    4. **Reduced inputs**: the networks retrained on the ``n_select`` most
       important joints (by permutation) and on ``n_components`` principal
       components.
    5. **A held-out stretch**: predicted against measured.
    6. **Random against session splits**: the models scored on the study's
       random 80/20 split of the rows (for the LSTM, of windows of
       ``sequence_length`` consecutive rows) and on held-out sessions.
    7. **A new surgeon** (simulated data only): the DFNN fine-tuned on
       ``new_surgeon_seconds`` of a surgeon the simulator had not used, and
       trained afresh on the same seconds, scored on another session of
       theirs, against Table 1's held-out-session error.

    Parameters
    ----------
    dataset : Dataset
        15 joint angles or 48 quaternion columns, targets roll, pitch, yaw,
        jaw; at least ``n_test_sessions + 2`` sessions.
    config : StudyConfig, default=StudyConfig()
    test_sessions : sequence of int or str, optional
        Held-out sessions (group indices or names); default
        ``config.n_test_sessions`` spread over the session order (the 2nd
        and 6th of six), not the last ones, which are often one surgeon's.
    progress : bool or callable, default=True
        Show a progress bar on stderr (where it is a terminal); or a
        factory ``progress(total=, desc=, unit=)`` of a tqdm-like bar.
    log : callable, optional
        Called with a line of text at each step (default: written above the
        progress bars when ``progress``).

    Returns
    -------
    StudyResults

    Notes
    -----
    scikit-learn's ``ConvergenceWarning`` (the MLP baseline stopping at its
    iteration limit) is silenced: the config sets the iterations on purpose.

    Examples
    --------
    >>> from handtool.datasets import make_hand_tool_dataset
    >>> data = make_hand_tool_dataset(n_sessions=3, duration_s=12.0, random_state=0)
    >>> config = StudyConfig.quick(layers=[1], units=[4], baselines=["linear"])
    >>> results = run_study(data, config=config, progress=False)
    >>> sorted(results.table)
    ['DFNN', 'LSTM', 'linear']
    >>> len(results.importance["top"]["permutation"])
    5
    """
    from sklearn.model_selection import train_test_split
    from tqdm.auto import tqdm

    from ..estimators import collect_fits, fit_pending
    from ..metrics import check_data, regression_report, rmse_per_output
    from ..preprocessing import JointImportanceSelector

    config = StudyConfig() if config is None else config
    if not isinstance(dataset, Dataset):
        raise ValueError(
            f"dataset must be a handtool.dataset.Dataset, got {type(dataset).__name__}."
        )
    if dataset.y.shape[1] != 4:
        raise ValueError(
            f"the study needs 4 targets (roll, pitch, yaw, jaw); the data set has "
            f"{list(dataset.target_names)!r}."
        )
    results = StudyResults(config=config)
    X, feature_names = study_arrays(dataset)
    y, groups = dataset.y, dataset.groups
    test_g = _pick_sessions(dataset, test_sessions, config.n_test_sessions)
    test = np.isin(groups, test_g)
    train_g = np.setdiff1d(np.unique(groups), test_g)
    n_folds = min(config.cv_folds, len(train_g))
    Xtr, ytr, gtr = X[~test], y[~test], groups[~test]
    Xte, yte, gte = X[test], y[test], groups[test]
    names = dataset.session_names
    check_data(
        Xtr,
        ytr,
        groups=gtr,
        target_names=list(dataset.target_names),
        session_names=list(names),
        what="training data",
    )
    results.data = {
        "rows": len(dataset),
        "train_rows": int((~test).sum()),
        "test_rows": int(test.sum()),
        "sessions": dataset.n_sessions,
        "session_names": list(names),
        "train_sessions": [names[g] for g in train_g],
        "cv_folds": n_folds,
        "test_sessions": [names[g] for g in test_g],
        "feature_names": list(feature_names),
        "target_names": list(dataset.target_names),
        "rate": dataset.meta.get("rate"),
        "source": dataset.meta.get("source", "unknown"),
        "representation": "quaternions -> joint angles"
        if dataset.X.shape[1] != len(feature_names)
        else "joint angles",
    }
    rs = config.random_state
    simulated = dataset.meta.get("source") == "handtool.datasets.make_hand_tool_dataset"
    new_surgeon = bool(config.new_surgeon_seconds) and simulated
    # the two sweeps, importance, the final fits, the scores, a new surgeon
    steps = 2 + 2 + 2 + 1 + int(new_surgeon)
    if callable(progress):  # the caller's bar (handtool reproduce: lines in a log)
        bar = progress(total=steps, desc="study", unit="fit")
    else:  # disable=None: a bar only where stderr is a terminal
        bar = tqdm(
            total=steps,
            desc="study",
            disable=None if progress else True,
            file=sys.stderr,
            unit="fit",
        )

    def _write(line: str) -> None:
        tqdm.write(line, file=sys.stderr)

    say = log if log is not None else (_write if progress else (lambda _line: None))
    clock = time.perf_counter

    def section(title: str) -> float:
        say(title)
        return clock()

    try:
        # 1. architecture sweep ------------------------------------------
        t0 = section(
            f"sweep: DFNN and LSTM over l={list(config.layers)} x n={list(config.units)}, "
            f"GroupKFold({n_folds}) over the training sessions, {config.max_epochs} epochs"
        )
        for name in ("dfnn", "lstm"):
            results.sweep[name] = sweep_architectures(
                Xtr, ytr, gtr, model=name, config=config, cv=n_folds, bar=bar
            )
        results.sweep["best"] = {k: results.sweep[k]["best"] for k in ("dfnn", "lstm")}
        results.timings["sweep"] = clock() - t0

        best = results.sweep["best"]

        # 3. importance (first: the reduced-input networks need its ranking)
        t0 = section("joint importance: tree MDI, and permutation on held-out sessions")
        bar.set_postfix_str("importance")
        mdi = JointImportanceSelector(
            method="mdi", k=config.n_select, random_state=rs
        ).fit(Xtr, ytr)
        bar.update(1)
        perm = JointImportanceSelector(
            method="permutation",
            k=config.n_select,
            n_repeats=config.importance_repeats,
            random_state=rs,
        ).fit(Xtr, ytr, groups=gtr)
        bar.update(1)
        results.importance = {
            "feature_names": list(feature_names),
            "target_names": list(dataset.target_names),
            "mdi": np.asarray(mdi.importances_).tolist(),
            "permutation": np.asarray(perm.importances_).tolist(),
            "top": {
                "mdi": [feature_names[i] for i in mdi.ranking_[: config.n_select]],
                "permutation": [
                    feature_names[i] for i in perm.ranking_[: config.n_select]
                ],
            },
        }
        results.timings["importance"] = clock() - t0

        # 2, 4, 6: every final model; the networks train together, in one batch
        top = [int(i) for i in perm.ranking_[: config.n_select]]
        n_pca = min(config.n_components, X.shape[1])
        t0 = section(
            "final models: Table 1 (best DFNN "
            f"l={best['dfnn'][0]} n={best['dfnn'][1]}, best LSTM "
            f"l={best['lstm'][0]} n={best['lstm'][1]}, baselines {list(config.baselines)}), "
            f"the networks on the {config.n_select} most important joints "
            f"{results.importance['top']['permutation']} and on {n_pca} principal "
            "components, and the random split's models; the networks trained in one batch"
        )
        idx_tr, idx_te = train_test_split(
            np.arange(len(X)),
            test_size=config.random_split,
            shuffle=True,
            random_state=rs,
        )
        lstm_model = build_model(
            "lstm", config, layers=best["lstm"][0], units=best["lstm"][1]
        )
        length = sequence_length(lstm_model)
        window, held = random_windows(groups, length, config.random_split, rs)

        def network(name: str, pca: int | None = None) -> Any:
            layers, units = best[name]
            return build_model(name, config, layers=layers, units=units, pca=pca)

        def baseline(name: str) -> Any:
            return build_model(name, config)

        svr_rows = {"svr": config.svr_max_rows}
        fits: dict[tuple[str, str], tuple[Any, Any, Any, Any, int | None]] = {}
        for name in ("dfnn", "lstm", *config.baselines):
            model = network(name) if name in ("dfnn", "lstm") else baseline(name)
            fits["table", name] = (model, Xtr, ytr, gtr, svr_rows.get(name))
        for name in ("dfnn", "lstm"):
            fits["top joints", name] = (network(name), Xtr[:, top], ytr, gtr, None)
            fits["principal components", name] = (
                network(name, pca=n_pca),
                Xtr,
                ytr,
                gtr,
                None,
            )
        for name in ("dfnn", *config.baselines):
            model = network(name) if name == "dfnn" else baseline(name)
            fits["random", name] = (
                model,
                X[idx_tr],
                y[idx_tr],
                None,
                svr_rows.get(name),
            )
        # The LSTM needs consecutive rows: a random split of windows of them.
        fits["random", "lstm"] = (
            network("lstm"),
            X[~held],
            y[~held],
            window[~held],
            None,
        )
        fit_s: dict[tuple[str, str], float] = {}
        owned: dict[tuple[str, str], int] = {}
        with collect_fits() as jobs:
            for key, (model, A, b, g, max_rows) in fits.items():
                bar.set_postfix_str(f"{key[0]}: {LABELS[key[1]]}")
                before, f0 = len(jobs), clock()
                fit_model(model, A, b, g, max_rows=max_rows)
                fit_s[key] = clock() - f0
                owned[key] = len(jobs) - before
        bar.update(1)
        bar.set_postfix_str(f"training {len(jobs)} networks")
        f0 = clock()
        fit_pending(jobs, n_jobs=config.n_jobs)
        share = (clock() - f0) / max(len(jobs), 1)
        for key in fit_s:  # a network's fit time: its share of the batch
            fit_s[key] += share * owned[key]
        bar.update(1)
        results.timings["fits"] = clock() - t0

        # scores ------------------------------------------------------------
        t0 = section(f"scores on the held-out sessions {results.data['test_sessions']}")
        preds, train_preds, times = {}, {}, {}
        for name in ("dfnn", "lstm", *config.baselines):
            model, *_ = fits["table", name]
            label = LABELS[name]
            pred, per_row = timed_predict(model, Xte, gte)
            preds[label], train_preds[label] = pred, predict_model(model, Xtr, gtr)
            times[label] = per_row / 1e6
            s_test, s_train = score(yte, pred), score(ytr, train_preds[label])
            max_rows = svr_rows.get(name)
            results.table[label] = {
                "rmse": s_test["rmse"],
                "r2_test": s_test["r2"],
                "r2_train": s_train["r2"],
                "nmse": s_test["nmse"],
                "predict_us": per_row,
                "step_us": step_time_us(model, Xte),
                "fit_s": fit_s["table", name],
                "fit_rows": min(len(Xtr), max_rows or len(Xtr)),
            }
            results.models[label] = model
        results.table_text = str(
            regression_report(
                yte,
                preds,
                target_names=list(dataset.target_names),
                y_train=ytr,
                y_train_pred=train_preds,
                predict_time=times,
            )
        )
        if dataset.y_true is not None:
            floor = rmse_per_output(dataset.y_true[test], yte)
            results.noise_floor = {"rmse": [float(v) for v in floor]}

        # 4. reduced inputs
        results.reduced = {
            "all joints": {},
            "top joints": {},
            "principal components": {},
        }
        for name in ("dfnn", "lstm"):
            label = LABELS[name]
            row = results.table[label]
            results.reduced["all joints"][label] = {
                "rmse": row["rmse"],
                "r2": row["r2_test"],
                "nmse": row["nmse"],
            }
            for variant, cols in (("top joints", top), ("principal components", None)):
                model, *_ = fits[variant, name]
                A_te = Xte if cols is None else Xte[:, cols]
                results.reduced[variant][label] = score(
                    yte, predict_model(model, A_te, gte)
                )
        results.reduced["inputs"] = {
            "all joints": list(feature_names),
            "top joints": results.importance["top"]["permutation"],
            "principal components": f"{config.n_components} components of the {X.shape[1]} standardised joints",
        }

        # 5. a held-out stretch
        g0 = int(test_g[0])
        rows = np.flatnonzero(groups == g0)
        t_s = dataset.t[rows]
        start = t_s[0] + min(3.0, 0.1 * (t_s[-1] - t_s[0]))
        window_rows = rows[(t_s >= start) & (t_s < start + config.stretch_s)]
        session_pred = {
            label: predict_model(results.models[label], X[rows], groups[rows])
            for label in ("DFNN", "LSTM")
        }
        pick = np.isin(rows, window_rows)
        results.stretch = {
            "session": names[g0],
            "t": dataset.t[window_rows].tolist(),
            "measured": y[window_rows].tolist(),
            "truth": None
            if dataset.y_true is None
            else dataset.y_true[window_rows].tolist(),
            "pred": {k: v[pick].tolist() for k, v in session_pred.items()},
            "target_names": list(dataset.target_names),
        }

        # 6. random 80/20 against held-out sessions
        for name in ("dfnn", *config.baselines):
            label = LABELS[name]
            model, *_ = fits["random", name]
            rnd = score(y[idx_te], predict_model(model, X[idx_te], None))
            row = results.table[label]
            results.splits[label] = {
                "random": rnd,
                "session": {
                    "rmse": row["rmse"],
                    "r2": row["r2_test"],
                    "nmse": row["nmse"],
                },
            }
        model, *_ = fits["random", "lstm"]
        # Whole sessions run from their start, as live; the held-out rows scored.
        rnd = score(y[held], predict_model(model, X, groups)[held])
        results.splits["LSTM"] = {
            "random": rnd,
            "session": {
                k: results.table["LSTM"][k2]
                for k, k2 in (("rmse", "rmse"), ("r2", "r2_test"), ("nmse", "nmse"))
            },
            "note": (
                f"a sequence model needs consecutive rows, so its random split is of "
                f"windows of {length} rows ({int(held.sum()):,} test rows in "
                f"{np.unique(window[held]).size} windows): it trains on the other "
                "windows, each its own sequence, and is scored on the test windows "
                "with every session run from its start, as live"
            ),
        }
        results.timings["scores"] = clock() - t0
        bar.update(1)

        # 7. a new surgeon -------------------------------------------------
        if new_surgeon:
            t0 = section(
                f"a new surgeon: the DFNN fine-tuned on {list(config.new_surgeon_seconds)} s "
                "of a surgeon the data do not have, and trained afresh on the same seconds"
            )
            bar.set_postfix_str("a new surgeon")
            results.new_surgeon = new_surgeon_study(
                results.models["DFNN"],
                dataset,
                float(np.mean(results.table["DFNN"]["rmse"])),
                layers=best["dfnn"][0],
                units=best["dfnn"][1],
                config=config,
            )
            results.timings["new surgeon"] = clock() - t0
            bar.update(1)
        elif config.new_surgeon_seconds:
            results.data["new_surgeon_note"] = (
                "not run: it needs the simulator's data (the simulator draws the new surgeon)"
            )
    finally:
        bar.close()
    return results
