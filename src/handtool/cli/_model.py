"""``handtool model show`` and ``model convert``: look into a model file, re-save an old one."""

from __future__ import annotations

import argparse
import json
from typing import Any

from ._common import (
    add_command,
    load_model,
    model_arguments,
    read_model_card,
    save_model,
)

EXAMPLE = """\
handtool model show dfnn.handtool            # the model card
handtool model show dfnn.handtool --json     # the same as JSON
handtool model convert old.joblib dfnn.handtool --trust-pickle   # re-save a pickle safely
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(
        subparsers,
        "model",
        help="show a model file's card, or re-save an old pickle as a safe model file",
        description=(
            "A model file (from 'handtool train' or handtool.save_model) holds the "
            "fitted model and its model card: the versions it was made with, its "
            "inputs and targets, the sessions it was trained on, held-out scores and "
            "notes. 'show' prints the card without loading the model. 'convert' "
            "loads an old pickle/joblib model file (only with --trust-pickle: a "
            "pickle can run code while it loads) and writes it as a model file, "
            "which loads without running anything from the file."
        ),
        example=EXAMPLE,
    )
    sub = p.add_subparsers(dest="model_command", metavar="<show|convert>")
    sub.required = True
    show = add_command(
        sub,
        "show",
        help="print the model card",
        description="Print a model file's card, without loading the model.",
        example="handtool model show dfnn.handtool\nhandtool model show dfnn.handtool --json",
    )
    show.add_argument("model", help="a model file")
    show.add_argument("--json", action="store_true", help="print the card as JSON")
    show.set_defaults(func=run_show)
    conv = add_command(
        sub,
        "convert",
        help="re-save a model file or an old pickle as a model file",
        description=(
            "Load a model file, or an old pickle/joblib model file with "
            "--trust-pickle, and write it as a model file (card kept, versions "
            "updated)."
        ),
        example="handtool model convert old.joblib dfnn.handtool --trust-pickle",
    )
    model_arguments(conv)
    conv.add_argument("output", help="the model file to write")
    conv.add_argument(
        "--overwrite", action="store_true", help="replace an existing output file"
    )
    conv.add_argument("--notes", help="notes to add to the card")
    conv.set_defaults(func=run_convert)


def format_card(card: dict[str, Any]) -> str:
    """The model card as aligned ``key: value`` lines, the main facts first.

    Examples
    --------
    >>> print(format_card({"model_class": "Ridge", "target_names": ["roll", "jaw"],
    ...                    "target_units": ["deg", "deg"], "notes": ""}))
    model:   Ridge
    targets: roll (deg), jaw (deg)
    """
    lines: list[tuple[str, str]] = []
    shown: set[str] = set()

    def add(label: str, key: str, value: Any = None) -> None:
        shown.add(key)
        if card.get(key) in (None, "", [], {}):
            return
        value = card[key] if value is None else value
        lines.append((label, value if isinstance(value, str) else _text(value)))

    add("model", "model_class")
    add("estimator", "estimator")
    names = card.get("feature_names") or []
    if names:
        what = card.get("representation") or "features"
        hand = card.get("hand_model")
        add(
            "inputs",
            "feature_names",
            f"{len(names)} {what}"
            + (f" of hand model {hand}" if hand else "")
            + f": {', '.join(map(str, names))}",
        )
        shown.update({"representation", "hand_model", "n_features_in"})
    else:
        add("inputs", "representation")
    targets = card.get("target_names") or []
    units = card.get("target_units") or [None] * len(targets)
    add(
        "targets",
        "target_names",
        ", ".join(
            f"{n} ({u})" if u else str(n) for n, u in zip(targets, units, strict=False)
        ),
    )
    shown.add("target_units")
    sessions = card.get("train_sessions") or []
    add(
        "trained on",
        "train_sessions",
        f"{len(sessions)} sessions: {', '.join(map(str, sessions))}"
        + (f" ({card['train_rows']:,} rows)" if card.get("train_rows") else ""),
    )
    shown.update({"train_rows", "train_session_digests"})
    scores = card.get("held_out_scores") or card.get("scores")
    shown.update({"held_out_scores", "scores"})
    if scores:
        lines.append(("held-out scores", _scores(scores, targets)))
    add("notes", "notes")
    add("created", "created")
    versions = card.get("versions") or {}
    add("made with", "versions", ", ".join(f"{k} {v}" for k, v in versions.items()))
    add("file format", "format_version", str(card.get("format_version", "")))
    for key in sorted(set(card) - shown):
        add(key, key)
    width = max((len(label) for label, _ in lines), default=0)
    return "\n".join(f"{label + ':':<{width + 1}} {value}" for label, value in lines)


def _text(value: Any) -> str:
    return json.dumps(value, default=str)


def _scores(scores: dict[str, Any], targets: list[str]) -> str:
    parts = []
    if scores.get("sessions"):
        parts.append(f"on {', '.join(map(str, scores['sessions']))}")
    for key in ("rmse", "r2"):
        values = scores.get(key)
        if isinstance(values, list) and len(values) == len(targets):
            parts.append(
                f"{key} "
                + ", ".join(
                    f"{t} {v:.3g}" for t, v in zip(targets, values, strict=True)
                )
            )
    rest = {k: v for k, v in scores.items() if k not in ("sessions", "rmse", "r2")}
    if rest:
        parts.append(_text(rest))
    return "; ".join(parts)


def run_show(args: argparse.Namespace) -> int:
    card = read_model_card(args.model)
    if args.json:
        print(json.dumps(card, indent=2, default=str))
    else:
        print(format_card(card))
    return 0


def run_convert(args: argparse.Namespace) -> int:
    from ..estimators import MODEL_FORMAT_VERSION

    model, card = load_model(args)
    keep = {
        k: v
        for k, v in card.items()
        if k not in ("versions", "created", "model_class", "format_version")
    }
    if card.get("versions"):
        keep["converted_from_versions"] = card["versions"]
    if args.notes:
        keep["notes"] = " ".join(filter(None, [keep.get("notes", ""), args.notes]))
    path = save_model(model, args.output, keep, overwrite=args.overwrite)
    print(f"{path} (model file format {MODEL_FORMAT_VERSION})")
    return 0
