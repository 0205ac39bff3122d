"""write_report: the study's results as Markdown, PNG figures and JSON."""

from __future__ import annotations

import datetime as _dt
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from .._files import commit_staged, discard_staged, staged_path
from ._study import StudyResults

__all__ = ["write_report"]


def _f(value: Any, digits: int = 2) -> str:
    if value is None:
        return "-"
    v = float(value)
    if not np.isfinite(v):
        return "-"
    return f"{v:.{digits}f}"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = [
        "| " + " | ".join(header) + " |",
        "|" + "|".join("---" for _ in header) + "|",
    ]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return [*out, ""]


def _figure(lines: list[str], figures: dict[str, Path], key: str, alt: str) -> None:
    if key in figures:
        lines += [f"![{alt}]({figures[key].name})", ""]


def _data_section(r: StudyResults) -> list[str]:
    d = r.data
    rate = f" at {d['rate']:g} Hz" if d.get("rate") else ""
    return [
        f"Data: `{d['source']}`, {d['rows']:,} rows{rate} in {d['sessions']} sessions "
        f"({d['representation']}).",
        "",
        f"- training sessions: {', '.join(d['train_sessions'])} ({d['train_rows']:,} rows); "
        f"the architecture is chosen by GroupKFold({d['cv_folds']}) cross-validation over them",
        f"- held-out test sessions: {', '.join(d['test_sessions'])} ({d['test_rows']:,} rows), "
        "never seen while training or choosing",
        f"- networks trained for {r.config.max_epochs} epochs; seed {r.config.random_state}",
        "",
    ]


def _sweep_section(r: StudyResults, figures: dict[str, Path]) -> list[str]:
    lines = ["## 1. Error and prediction time against layers l and units n", ""]
    lines += [
        f"Each candidate is cross-validated over the training sessions "
        f"(GroupKFold({r.data['cv_folds']}): trained on the other folds' sessions, "
        "scored on the fold's own, every candidate and fold trained in one batch): "
        "normalised MSE (the MSE of the standardised outputs, as the study reported; "
        "1 is as good as predicting the mean), its mean and standard deviation over "
        "the folds, and the prediction time per sample, both for batch `predict` and "
        "for the real-time stepper that `handtool teleop` runs (one row in, one "
        "command out). The spread over the folds is as large as many differences "
        "between cells: a best cell within one standard deviation of another is not "
        "clearly better.",
        "",
    ]
    _figure(
        lines,
        figures,
        "sweep",
        "cross-validated error (mean and spread over the folds) and prediction time against l and n",
    )
    for key, label in (("dfnn", "DFNN"), ("lstm", "LSTM")):
        s = r.sweep[key]
        header = ["l \\ n", *[str(u) for u in s["units"]]]
        rows = []
        for i, layers in enumerate(s["layers"]):
            cells = [
                f"{_f(s['nmse'][i][j], 3)} ± {_f(s['nmse_std'][i][j], 3)} / "
                f"{_f(s['step_us'][i][j], 1)} µs"
                for j in range(len(s["units"]))
            ]
            rows.append([str(layers), *cells])
        lines += [
            f"{label}: cross-validated normalised MSE ± standard deviation over the "
            f"folds / step time (best l = {s['best'][0]}, n = {s['best'][1]})",
            "",
        ]
        lines += _table(header, rows)
    return lines


def _table_section(r: StudyResults) -> list[str]:
    names = r.data["target_names"]
    lines = ["## 2. Table 1: held-out sessions", ""]
    lines += [
        "RMSE in degrees (angle differences wrapped to [-180, 180)), r2 on the training "
        "and on the held-out rows, prediction time per sample (batch `predict`, and the "
        "real-time one-row step).",
        "",
    ]
    rows = []
    for model, t in r.table.items():
        for k, out in enumerate(names):
            rows.append(
                [
                    model if k == 0 else "",
                    out,
                    _f(t["rmse"][k]),
                    _f(t["r2_train"][k]),
                    _f(t["r2_test"][k]),
                    _f(t["predict_us"], 1) if k == 0 else "",
                    _f(t["step_us"], 1) if k == 0 else "",
                    _f(t["fit_s"], 1) if k == 0 else "",
                ]
            )
    header = [
        "model",
        "output",
        "RMSE (deg)",
        "r2 train",
        "r2 test",
        "predict (µs/sample)",
        "step (µs)",
        "fit (s)",
    ]
    lines += _table(header, rows)
    if r.noise_floor is not None:
        floor = ", ".join(
            f"{n} {_f(v)}" for n, v in zip(names, r.noise_floor["rmse"], strict=True)
        )
        lines += [
            f"Noise floor: the measured targets differ from the simulator's truth by RMSE {floor} deg; "
            "no model can score much below that against measured targets.",
            "",
        ]
    svr = r.table.get("SVR")
    if svr is not None and svr["fit_rows"] < r.data["train_rows"]:
        lines += [
            f"SVR was trained on {svr['fit_rows']:,} evenly spaced training rows (its fit is quadratic in the rows).",
            "",
        ]
    return lines


def _importance_section(r: StudyResults, figures: dict[str, Path]) -> list[str]:
    imp = r.importance
    lines = ["## 3. Which joints matter", ""]
    lines += [
        "Importance of each joint for each output, two ways: the study's mean decrease "
        "in impurity of a decision tree fitted per output on the training rows, and "
        "permutation importance (the drop in each output's r2 when a joint's column is "
        "shuffled) measured on training sessions held out from the fit. MDI rewards "
        "what a tree can split on in its training data; permutation measures what "
        "generalises.",
        "",
    ]
    _figure(
        lines, figures, "importance", "joint importance per output, MDI and permutation"
    )
    mdi, perm = imp["top"]["mdi"], imp["top"]["permutation"]
    both = [j for j in perm if j in mdi]
    lines += [
        f"- top {len(mdi)} by tree MDI: **{', '.join(mdi)}**",
        f"- top {len(perm)} by permutation: **{', '.join(perm)}**",
        f"- in both: {', '.join(both) if both else 'none'}",
        "",
    ]
    return lines


def _reduced_section(r: StudyResults, figures: dict[str, Path]) -> list[str]:
    names = r.data["target_names"]
    lines = ["## 4. Fewer inputs: the most important joints, principal components", ""]
    inputs = r.reduced["inputs"]
    lines += [
        f"The networks at their best (l, n), retrained on the {len(inputs['top joints'])} most "
        f"important joints by permutation ({', '.join(inputs['top joints'])}) and on "
        f"{inputs['principal components']}, scored on the held-out sessions.",
        "",
    ]
    _figure(lines, figures, "reduced", "held-out error on reduced inputs")
    rows = []
    for variant in ("all joints", "top joints", "principal components"):
        for model, s in r.reduced[variant].items():
            rows.append([model, variant, _f(s["nmse"], 3), *[_f(v) for v in s["rmse"]]])
    lines += _table(
        ["model", "inputs", "normalised MSE", *[f"RMSE {n}" for n in names]], rows
    )
    return lines


def _stretch_section(r: StudyResults, figures: dict[str, Path]) -> list[str]:
    s = r.stretch
    t = s["t"]
    span = f"{t[0]:.1f}-{t[-1]:.1f} s" if t else "empty"
    lines = ["## 5. Predicted against measured", ""]
    lines += [
        f"Held-out session {s['session']}, {span}: the measured targets, the DFNN's and the LSTM's predictions."
    ]
    if s.get("truth") is not None:
        lines[-1] += " The dotted line is the simulator's noise-free truth."
    lines += [""]
    _figure(
        lines, figures, "stretch", "predicted against measured roll, pitch, yaw and jaw"
    )
    return lines


def _new_surgeon_section(r: StudyResults, figures: dict[str, Path]) -> list[str]:
    ns = r.new_surgeon
    lines = ["## 7. A new surgeon", ""]
    if ns is None:
        note = r.data.get("new_surgeon_note", "not run (no seconds asked for)")
        return [*lines, f"The new-surgeon comparison was {note}.", ""]
    goal = ns["goal_ratio"] * ns["reference"]
    lines += [
        f"A surgeon the simulator had not used (another hand size, posture, "
        f"synergies, tempo and grip) records a short session; the study's "
        f"{ns['model']} (trained on the training sessions) is fine-tuned on its "
        "first seconds (the scalers kept, the network trained on from its weights, "
        "a fifth of the rows held out for early stopping), and a DFNN of the same "
        "architecture is trained from scratch on the same seconds the same way. "
        f"Both are scored on another session of the new surgeon "
        f"({ns['test_rows']:,} rows). The reference is the DFNN's held-out-session "
        f"error on surgeons seen in training (Table 1): {_f(ns['reference'])} deg; "
        f"the goal, within {ns['goal_ratio']:g} times it ({_f(goal)} deg).",
        "",
    ]
    _figure(lines, figures, "new_surgeon", "new-surgeon error against seconds of data")
    rows = []
    for s, n, tuned, fresh in zip(
        ns["seconds"], ns["rows"], ns["fine_tuned"], ns["scratch"], strict=True
    ):
        rows.append(
            [
                f"{s:g}",
                f"{n:,}",
                _f(tuned),
                _f(fresh),
                f"{tuned / ns['reference']:.2f}x",
            ]
        )
    lines += _table(
        [
            "seconds of the new surgeon",
            "rows",
            "fine-tuned RMSE (deg)",
            "from scratch RMSE (deg)",
            "fine-tuned / reference",
        ],
        rows,
    )
    at60 = [
        t for s, t in zip(ns["seconds"], ns["fine_tuned"], strict=True) if s == 60.0
    ]
    if at60:
        ratio = at60[0] / ns["reference"]
        verdict = "within" if ratio <= ns["goal_ratio"] else "not within"
        lines += [
            f"With 60 s of the new surgeon, the fine-tuned DFNN is at {ratio:.2f} times "
            f"the seen surgeons' held-out-session error: {verdict} the goal of "
            f"{ns['goal_ratio']:g}x.",
            "",
        ]
    return lines


def _splits_section(r: StudyResults, figures: dict[str, Path]) -> list[str]:
    lines = ["## 6. Random split against held-out sessions", ""]
    pct = round(100 * r.config.random_split)
    rate = r.data.get("rate")
    sampled = (
        f"sampled at {rate:g} Hz have near-copies {1e3 / rate:.0f} ms away"
        if rate
        else "have near-copies one sample apart"
    )
    lines += [
        f"The study split its rows at random, {100 - pct}/{pct}. Rows of a time series "
        f"{sampled}, so a random split tests a model on rows it has all but seen. "
        "The same models, scored both ways (the LSTM, which needs consecutive rows, "
        "on a random split of windows of them):",
        "",
    ]
    _figure(lines, figures, "splits", "random split against held-out sessions")
    rows = []
    for model, s in r.splits.items():
        sess = s["session"]
        if s.get("random") is None:
            rows.append(
                [
                    model,
                    "-",
                    _f(np.mean(sess["rmse"])),
                    "-",
                    "-",
                    _f(np.mean(sess["r2"]), 3),
                ]
            )
            continue
        rnd = s["random"]
        a, b = float(np.mean(rnd["rmse"])), float(np.mean(sess["rmse"]))
        rows.append(
            [
                model,
                _f(a),
                _f(b),
                _f(b / a if a > 0 else float("nan"), 1) + "x",
                _f(np.mean(rnd["r2"]), 3),
                _f(np.mean(sess["r2"]), 3),
            ]
        )
    header = [
        "model",
        "mean RMSE, random",
        "mean RMSE, sessions",
        "ratio",
        "mean r2, random",
        "mean r2, sessions",
    ]
    lines += _table(header, rows)
    notes = [f"{m}: {s['note']}." for m, s in r.splits.items() if s.get("note")]
    if notes:
        lines += [*notes, ""]
    return lines


def write_report(
    results: StudyResults,
    out_dir: str | Path,
    *,
    figures: bool = True,
    title: str = "handtool: the study, reproduced",
    preamble: str = "",
) -> Path:
    """Write ``report.md``, the PNG figures and ``results.json`` to a folder.

    Parameters
    ----------
    results : StudyResults
        From :func:`run_study`.
    out_dir : str or Path
        Created if missing; files in it are overwritten. Every file is
        written under a staged name and they all get their names at the
        end, so a failure (a figure that cannot be drawn) leaves no partial
        output behind.
    figures : bool, default=True
        Draw the figures (needs matplotlib, the ``plots`` extra).
    title : str
        The report's first heading.
    preamble : str, default=""
        Markdown put before the results (e.g. where the data came from).

    Returns
    -------
    path : Path
        The Markdown file.

    Examples
    --------
    >>> import tempfile
    >>> from handtool.datasets import make_hand_tool_dataset
    >>> from handtool.report import StudyConfig, run_study
    >>> data = make_hand_tool_dataset(n_sessions=3, duration_s=8.0, random_state=0)
    >>> config = StudyConfig.quick(layers=[1], units=[4], max_epochs=1, baselines=["linear"])
    >>> results = run_study(data, config=config, progress=False)
    >>> with tempfile.TemporaryDirectory() as d:
    ...     path = write_report(results, d, figures=False)
    ...     text = path.read_text()
    ...     sorted(p.name for p in path.parent.iterdir())
    ['report.md', 'results.json']
    >>> "## 6. Random split against held-out sessions" in text
    True
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    staged: dict[Path, Path] = {}

    def stage(path: Path) -> Path:
        staged[path] = staged_path(path)
        return staged[path]

    try:
        _write_into(results, out, stage, figures, title, preamble)
        for path, tmp in staged.items():  # all complete: give them their names
            commit_staged(tmp, path)
    finally:
        for path, tmp in staged.items():
            discard_staged(tmp, path)
    return out / "report.md"


def _write_into(
    results: StudyResults,
    out: Path,
    stage: Any,
    figures: bool,
    title: str,
    preamble: str,
) -> None:
    drawn: dict[str, Path] = {}
    if figures:
        from ._figures import write_figures

        drawn = write_figures(results, out, path_for=stage)
    now = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    lines = [f"# {title}", "", f"Written by handtool {__version__} on {now}.", ""]
    if preamble:
        lines += [preamble.rstrip(), ""]
    lines += _data_section(results)
    lines += _sweep_section(results, drawn)
    lines += _table_section(results)
    lines += _importance_section(results, drawn)
    lines += _reduced_section(results, drawn)
    lines += _stretch_section(results, drawn)
    lines += _splits_section(results, drawn)
    if results.config.new_surgeon_seconds:
        lines += _new_surgeon_section(results, drawn)
    spent = ", ".join(f"{k} {v:.0f} s" for k, v in results.timings.items())
    lines += ["---", "", f"Time spent: {spent}. Every number is in `results.json`.", ""]
    stage(out / "report.md").write_text("\n".join(lines), encoding="utf-8")
    stage(out / "results.json").write_text(results.to_json() + "\n", encoding="utf-8")
