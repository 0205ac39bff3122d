"""The report's figures: matplotlib Figures on the Agg canvas, colour-blind-safe colours."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["FIGURES", "PALETTE", "sweep_figure", "write_figures"]

#: The PNG files :func:`write_figures` writes.
FIGURES = (
    "sweep.png",
    "importance.png",
    "reduced.png",
    "stretch.png",
    "splits.png",
    "new_surgeon.png",
)

#: Okabe & Ito's colour-blind-safe palette (blue, orange, bluish green,
#: vermillion, reddish purple, sky blue, yellow, black).
PALETTE = (
    "#0072B2",
    "#E69F00",
    "#009E73",
    "#D55E00",
    "#CC79A7",
    "#56B4E9",
    "#F0E442",
    "#000000",
)
_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")
_STYLES = ("-", "--", "-.", ":")
#: Sequential colour map for heat maps, readable with every colour deficiency.
HEATMAP = "cividis"


def _figure(**kwargs: Any) -> Any:
    """A matplotlib Figure drawn by the Agg canvas, outside pyplot.

    No backend is switched and no pyplot state is touched, so drawing the
    report from a Jupyter session or a GUI program leaves their figures alone.
    """
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as err:  # pragma: no cover - depends on the install
        raise ImportError(
            "the report's figures need matplotlib; install handtool[plots] "
            "(pip install 'handtool[plots]'), or pass figures=False for a report "
            "without figures."
        ) from err
    fig = Figure(**kwargs)
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Any, path: Path) -> Path:
    fig.savefig(path, dpi=110, bbox_inches="tight")
    return path


def sweep_figure(sweep: dict[str, Any], path: Path) -> Path:
    """Cross-validated error and prediction time against l and n, for DFNN and LSTM.

    The error's points are the means over the folds, its bars one standard
    deviation over the folds (``nmse_std``), the points staggered along n
    so the bars of different l stay apart.
    """
    fig = _figure(figsize=(10, 7))
    axes = fig.subplots(2, 2, sharex=True, squeeze=False)
    for col, (key, label) in enumerate((("dfnn", "DFNN"), ("lstm", "LSTM"))):
        s = sweep[key]
        units = np.asarray(s["units"], dtype=float)
        for row, (metric, ylabel) in enumerate(
            (
                ("nmse", "normalised MSE\n(CV mean ± sd over folds)"),
                ("step_us", "prediction time per sample\n(µs, one-row step)"),
            )
        ):
            ax = axes[row][col]
            grid = np.asarray(s[metric], dtype=float)
            spread = s.get("nmse_std") if metric == "nmse" else None
            n_l = len(s["layers"])
            for i, layers in enumerate(s["layers"]):
                style = {
                    "color": PALETTE[i % len(PALETTE)],
                    "marker": _MARKERS[i % len(_MARKERS)],
                    "linestyle": _STYLES[i % len(_STYLES)],
                    "label": f"l = {layers}",
                }
                if spread is None:
                    ax.plot(units, grid[i], **style)
                else:
                    x = units * 2.0 ** (0.06 * (i - (n_l - 1) / 2))
                    ax.errorbar(
                        x,
                        grid[i],
                        yerr=np.asarray(spread, float)[i],
                        capsize=3,
                        **style,
                    )
            if metric == "nmse":
                best_l, best_n = s["best"]
                i, j = s["layers"].index(best_l), s["units"].index(best_n)
                x_best = units[j] * (
                    2.0 ** (0.06 * (i - (n_l - 1) / 2)) if spread is not None else 1.0
                )
                ax.plot([x_best], [grid[i, j]], "o", ms=14, mfc="none", mec="black")
                ax.set_title(f"{label}: best l = {best_l}, n = {best_n}")
            ax.set_xscale("log", base=2)
            ax.set_xticks(units, [f"{u:g}" for u in units])
            ax.set_ylabel(ylabel)
            ax.grid(True, alpha=0.3)
            if row == 1:
                ax.set_xlabel("units per layer n")
            ax.legend(fontsize=8)
    return _save(fig, path)


def importance_figure(importance: dict[str, Any], path: Path) -> Path:
    """Outputs x joints heat maps, MDI and permutation, each output scaled to sum 1."""
    joints = importance["feature_names"]
    targets = importance["target_names"]
    fig = _figure(figsize=(11, 5.8))
    axes = fig.subplots(2, 1, squeeze=False)
    for ax, (key, title) in zip(
        axes[:, 0],
        (
            ("mdi", "tree MDI (the study's)"),
            ("permutation", "permutation importance on held-out sessions"),
        ),
        strict=True,
    ):
        m = np.clip(np.asarray(importance[key], dtype=float), 0.0, None)
        total = m.sum(axis=1, keepdims=True)
        share = np.divide(m, total, out=np.zeros_like(m), where=total > 0)
        im = ax.imshow(share, aspect="auto", cmap=HEATMAP, vmin=0.0)
        ax.set_xticks(range(len(joints)), joints, rotation=45, ha="right", fontsize=8)
        ax.set_yticks(range(len(targets)), targets)
        top = importance["top"][key]
        ax.set_title(f"{title}; top {len(top)}: {', '.join(top)}", fontsize=10)
        for j, name in enumerate(joints):
            if name in top:
                ax.get_xticklabels()[j].set_fontweight("bold")
        fig.colorbar(im, ax=ax, label="share of the output's importance")
    fig.tight_layout()
    return _save(fig, path)


def stretch_figure(stretch: dict[str, Any], path: Path) -> Path:
    """Predicted against measured roll, pitch, yaw and jaw over a held-out stretch."""
    names = stretch["target_names"]
    t = np.asarray(stretch["t"], dtype=float)
    measured = np.asarray(stretch["measured"], dtype=float)
    fig = _figure(figsize=(10, 2.2 * len(names)))
    axes = fig.subplots(len(names), 1, sharex=True, squeeze=False)
    for k, ax in enumerate(axes[:, 0]):
        ax.plot(t, measured[:, k], color=PALETTE[7], lw=1.6, label="measured")
        if stretch.get("truth") is not None:
            truth = np.asarray(stretch["truth"], dtype=float)
            ax.plot(
                t,
                truth[:, k],
                color="#999999",
                lw=1.0,
                ls=":",
                label="true (simulator)",
            )
        for i, (label, pred) in enumerate(stretch["pred"].items()):
            ax.plot(
                t,
                np.asarray(pred, dtype=float)[:, k],
                color=PALETTE[i],
                lw=1.2,
                ls=_STYLES[(i + 1) % len(_STYLES)],
                label=label,
            )
        ax.set_ylabel(f"{names[k]} (deg)")
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(ncol=4, fontsize=8, loc="upper right")
    axes[0, 0].set_title(f"held-out session {stretch['session']}")
    axes[-1, 0].set_xlabel("time in session (s)")
    fig.tight_layout()
    return _save(fig, path)


def _bars(ax: Any, groups: list[str], series: dict[str, list[float]]) -> None:
    width = 0.8 / max(len(series), 1)
    x = np.arange(len(groups))
    hatches = ("", "//", "..", "xx")
    for i, (label, values) in enumerate(series.items()):
        ax.bar(
            x + (i - (len(series) - 1) / 2) * width,
            values,
            width,
            color=PALETTE[i % len(PALETTE)],
            hatch=hatches[i % len(hatches)],
            edgecolor="black",
            linewidth=0.5,
            label=label,
        )
    ax.set_xticks(x, groups)
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=8)


def splits_figure(splits: dict[str, Any], path: Path) -> Path:
    """Mean RMSE on a random 80/20 split of rows against held-out sessions."""
    models = [m for m, s in splits.items() if s.get("random") is not None]
    fig = _figure(figsize=(8, 4))
    ax = fig.subplots()
    _bars(
        ax,
        models,
        {
            "random split of rows (the study's; LSTM: of windows)": [
                float(np.mean(splits[m]["random"]["rmse"])) for m in models
            ],
            "held-out sessions": [
                float(np.mean(splits[m]["session"]["rmse"])) for m in models
            ],
        },
    )
    ax.set_ylabel("mean RMSE over roll, pitch, yaw, jaw (deg)")
    ax.set_title("how much a random split of a time series flatters a model")
    fig.tight_layout()
    return _save(fig, path)


def reduced_figure(reduced: dict[str, Any], path: Path) -> Path:
    """Held-out normalised MSE of the networks on every input variant."""
    variants = [
        v for v in ("all joints", "top joints", "principal components") if v in reduced
    ]
    models = list(reduced[variants[0]])
    fig = _figure(figsize=(8, 4))
    ax = fig.subplots()
    _bars(ax, models, {v: [reduced[v][m]["nmse"] for m in models] for v in variants})
    ax.set_ylabel("normalised MSE (held-out sessions)")
    ax.set_title(
        "networks on all joints, the most important joints, principal components"
    )
    fig.tight_layout()
    return _save(fig, path)


def new_surgeon_figure(ns: dict[str, Any], path: Path) -> Path:
    """New-surgeon error against seconds of their data: fine-tuned, from scratch."""
    fig = _figure(figsize=(7, 4.2))
    ax = fig.subplots()
    seconds = np.asarray(ns["seconds"], dtype=float)
    tuned = np.asarray(ns["fine_tuned"], dtype=float)
    fresh = np.asarray([np.nan if v is None else v for v in ns["scratch"]], dtype=float)
    ax.plot(seconds, tuned, color=PALETTE[0], marker="o", label="fine-tuned")
    ax.plot(seconds, fresh, color=PALETTE[1], marker="s", ls="--", label="from scratch")
    ref = float(ns["reference"])
    ax.axhline(ref, color=PALETTE[7], lw=1.0, label="seen surgeons, held-out session")
    ax.axhline(
        ns["goal_ratio"] * ref,
        color=PALETTE[7],
        lw=1.0,
        ls=":",
        label=f"goal: {ns['goal_ratio']:g}x that",
    )
    ax.set_xticks(seconds, [f"{s:g}" for s in seconds])
    ax.set_xlabel("seconds of the new surgeon's data")
    ax.set_ylabel("mean RMSE over roll, pitch, yaw, jaw (deg)")
    ax.set_title(f"a new surgeon: {ns['model']}")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def write_figures(
    results: Any, out_dir: Path, *, path_for: Any = None
) -> dict[str, Path]:
    """Write every figure of a :class:`StudyResults` as PNG; returns name -> path.

    ``path_for(path)``, when given, says where the figure meant for ``path``
    is written instead (e.g. a staged name); the returned paths are the
    meant ones.
    """
    out_dir = Path(out_dir)
    draw = [
        ("sweep", sweep_figure, results.sweep),
        ("importance", importance_figure, results.importance),
        ("reduced", reduced_figure, results.reduced),
        ("stretch", stretch_figure, results.stretch),
        ("splits", splits_figure, results.splits),
    ]
    if results.new_surgeon is not None:
        draw.append(("new_surgeon", new_surgeon_figure, results.new_surgeon))
    drawn = {}
    for key, func, data in draw:
        path = out_dir / f"{key}.png"
        func(data, path if path_for is None else path_for(path))
        drawn[key] = path
    return drawn
