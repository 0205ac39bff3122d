"""Pieces every sub-command shares: help text, progress, files, devices."""

from __future__ import annotations

import argparse
import json
import sys
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from .._json import json_default
from ..exceptions import HandtoolError

__all__ = [
    "add_command",
    "at_least",
    "load_dataset",
    "load_model",
    "make_device",
    "needs_terminal",
    "operator_prompt",
    "parse_tools",
    "progress",
    "save_model",
    "status",
]

MODEL_FORMAT = "handtool.model/1"


def add_command(
    subparsers: argparse._SubParsersAction,
    name: str,
    *,
    help: str,
    description: str,
    example: str,
) -> argparse.ArgumentParser:
    """A sub-command whose ``--help`` ends with an example."""
    return subparsers.add_parser(
        name,
        help=help,
        description=description,
        epilog="example:\n"
        + "\n".join(f"  {line}" for line in example.strip().splitlines()),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )


def status(message: str) -> None:
    """A progress line on stderr (stdout stays for results)."""
    print(message, file=sys.stderr, flush=True)


def needs_terminal(
    command: str, hint: str = "or use --simulate where the command has it"
) -> HandtoolError:
    """The error for a prompt whose stdin ended (not an interactive terminal)."""
    return HandtoolError(
        f"'handtool {command}' asks the operator to press Enter at each step, and "
        "needs an interactive terminal, but its stdin ended (it is a file, a pipe "
        f"or /dev/null). Run it in a terminal, {hint}."
    )


def operator_prompt(
    command: str, hint: str = "or use --simulate"
) -> Callable[[str], str]:
    """``input`` for operator prompts: an ended stdin is a HandtoolError, not EOFError."""

    def ask(text: str) -> str:
        try:
            return input(text)
        except EOFError:
            print(file=sys.stderr)  # end the prompt's line
            raise needs_terminal(command, hint) from None

    return ask


def at_least(flag: str, value: Any, low: float, what: str = "") -> Any:
    """Check a numeric option before any work starts; ``None`` passes.

    Examples
    --------
    >>> at_least("--epochs", 5, 1)
    5
    >>> at_least("--epochs", 0, 1, "train for at least one epoch")
    Traceback (most recent call last):
    ...
    ValueError: --epochs 0 must be >= 1: train for at least one epoch.
    """
    if value is not None and value < low:
        raise ValueError(
            f"{flag} {value!r} must be >= {low:g}" + (f": {what}." if what else ".")
        )
    return value


def progress(
    iterable: Any = None,
    *,
    total: float | None = None,
    desc: str = "",
    unit: str = "it",
    **kwargs: Any,
) -> Any:
    """A tqdm bar on stderr, shown where stderr is a terminal.

    ``HANDTOOL_PROGRESS=1`` shows it anyway, ``HANDTOOL_PROGRESS=0`` never.
    """
    import os

    from tqdm.auto import tqdm

    disable = {"0": True, "1": False}.get(os.environ.get("HANDTOOL_PROGRESS", ""))
    return tqdm(
        iterable,
        total=total,
        desc=desc,
        unit=unit,
        file=sys.stderr,
        disable=disable,
        **kwargs,
    )


# ---------------------------------------------------------------- files
def load_dataset(path: str | Path) -> Any:
    """A :class:`~handtool.dataset.Dataset` from a ``.npz`` file, with a clear error."""
    from ..dataset import Dataset

    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(
            f"--data {str(path)!r}: no such file; make one with 'handtool align "
            "SESSION.mcap ... -o data.npz', or leave --data out to use the simulator."
        )
    try:
        return Dataset.load(p)
    except FileNotFoundError:
        raise
    except (ValueError, EOFError, OSError, KeyError, zipfile.BadZipFile) as err:
        if isinstance(err, ValueError) and "handtool" in str(err):
            raise  # Dataset.load's own message: not a Dataset, another format
        raise ValueError(
            f"--data {str(path)!r} is not a handtool data set file (a .npz written by "
            "'handtool align' or Dataset.save); numpy cannot read it as one "
            f"({type(err).__name__})."
        ) from err


def save_model(model: Any, path: str | Path, meta: Mapping[str, Any]) -> Path:
    """Write a fitted model with what it was trained on (joblib pickle)."""
    import joblib

    from .. import __version__

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    joblib.dump(
        {
            "format": MODEL_FORMAT,
            "handtool": __version__,
            "meta": dict(meta),
            "model": model,
        },
        p,
    )
    return p


def load_model(path: str | Path) -> tuple[Any, dict[str, Any]]:
    """Read a file written by :func:`save_model` (only load files you trust: it is a pickle)."""
    import joblib

    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(
            f"model {str(path)!r}: no such file; write one with 'handtool train -o {p.name}'."
        )
    not_model = (
        f"{str(path)!r} is not a handtool model file (written by 'handtool train'); "
        "load other models in Python and use handtool.streaming.make_stepper"
    )
    if p.is_dir():
        raise ValueError(f"{not_model}: it is a folder.")
    try:
        data = joblib.load(p)
    except Exception as err:  # a pickle of anything fails in any way
        reason = " ".join(f"{type(err).__name__}: {err}".split())
        raise ValueError(
            f"{not_model} (it does not unpickle: {reason[:200]})."
        ) from err
    if not isinstance(data, dict) or data.get("format") != MODEL_FORMAT:
        raise ValueError(f"{not_model}.")
    return data["model"], dict(data.get("meta", {}))


# -------------------------------------------------------------- devices
def parse_tools(text: str | None) -> dict[str, Any] | None:
    """``--tools wrist=wrist.rom,tool=tool.rom`` -> mapping; ``emulated`` -> synthetic ROMs.

    Examples
    --------
    >>> parse_tools("wrist=w.rom,tool=t.rom")
    {'wrist': 'w.rom', 'tool': 't.rom'}
    >>> sorted(parse_tools("emulated"))
    ['tool', 'wrist']
    """
    if text is None:
        return None
    if text.strip() == "emulated":
        from ..devices.polaris import synthetic_rom

        return {"wrist": synthetic_rom("wrist"), "tool": synthetic_rom("tool")}
    tools: dict[str, Any] = {}
    for part in text.split(","):
        name, sep, rom = part.partition("=")
        if not sep or not name.strip() or not rom.strip():
            raise ValueError(
                f"--tools {text!r}: give name=file.rom pairs separated by commas, e.g. "
                "--tools wrist=wrist.rom,tool=tool.rom (or --tools emulated for the "
                "emulator's own tools)."
            )
        tools[name.strip()] = rom.strip()
    return tools


def make_device(url: str, *, tools: str | None = None, **opts: Any) -> Any:
    """The driver for a device URL, constructed but not opened.

    ``tools`` is the ``--tools`` text, for trackers (see :func:`parse_tools`).
    """
    from ..devices import parse_device_url, resolve

    parsed = parse_tools(tools)
    if parsed is not None:
        opts["tools"] = parsed
    cls = resolve(parse_device_url(url).plugin)
    return cls(url, **opts)


def _json_or_str(value: Any) -> Any:
    try:
        return json_default(value)
    except TypeError:
        return str(value)


def write_json(path: str | Path, data: Any) -> Path:
    """Write plain data as indented JSON."""
    p = Path(path)
    text = json.dumps(data, indent=2, default=_json_or_str)
    p.write_text(text + "\n", encoding="utf-8")
    return p
