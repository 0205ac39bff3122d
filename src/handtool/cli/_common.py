"""Pieces every sub-command shares: help text, progress, files, devices."""

from __future__ import annotations

import argparse
import json
import sys
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from ..exceptions import HandtoolError

__all__ = [
    "add_command",
    "at_least",
    "load_dataset",
    "load_model",
    "make_device",
    "model_arguments",
    "needs_terminal",
    "operator_prompt",
    "parse_tools",
    "progress",
    "read_model_card",
    "refuse_overwrite",
    "save_model",
    "status",
]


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
    """A :class:`~handtool.datasets.Dataset` from a ``.npz`` file, with a clear error."""
    from ..datasets import Dataset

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


def refuse_overwrite(flag: str, path: str | Path | None, overwrite: bool) -> None:
    """An existing output file is an error unless ``--overwrite`` was given.

    Called before any work starts, so a long run never ends in a refusal.

    Examples
    --------
    >>> refuse_overwrite("-o", None, False)  # nothing asked for, nothing to check
    """
    if path is None or overwrite:
        return
    p = Path(path)
    if p.exists():
        raise FileExistsError(
            f"{flag} {str(path)!r} exists; pass --overwrite to replace it, or "
            "choose another name."
        )


def save_model(
    model: Any, path: str | Path, card: Mapping[str, Any], *, overwrite: bool = False
) -> Path:
    """:func:`handtool.save_model`, refusing in CLI flags to replace a file."""
    from ..estimators import save_model as save

    refuse_overwrite("-o", path, overwrite)
    return save(model, path, overwrite=True, **dict(card))


def model_arguments(p: argparse.ArgumentParser) -> None:
    """The model file argument and the two ways to trust more than the allow-list."""
    p.add_argument(
        "model", help="a model file (from 'handtool train' or handtool.save_model)"
    )
    p.add_argument(
        "--trust-pickle",
        action="store_true",
        help=(
            "load an old pickle/joblib model file: it can run any code while it "
            "loads, so only for a file whose origin you trust"
        ),
    )
    p.add_argument(
        "--trust-type",
        action="append",
        default=[],
        metavar="TYPE",
        help="allow this type (module.Class) in the model file (repeatable)",
    )


def load_model(args: argparse.Namespace) -> tuple[Any, dict[str, Any]]:
    """The model named on the command line and its card; errors name CLI flags."""
    import warnings

    from ..estimators import ModelFileError, PickleLoadWarning
    from ..estimators import load_model as load

    trusted: bool | list[str] = True if args.trust_pickle else list(args.trust_type)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", UserWarning)
            model, card = load(args.model, trusted=trusted, return_card=True)
    except ModelFileError as err:
        err.args = (err.cli_message,)
        raise
    for w in caught:
        message = w.message
        if isinstance(message, PickleLoadWarning):
            message = message.cli_message
        status(f"WARNING: {message}")
    return model, card


def read_model_card(path: str) -> dict[str, Any]:
    """:func:`handtool.read_model_card`; errors name CLI flags."""
    from ..estimators import ModelFileError
    from ..estimators import read_model_card as read

    try:
        return read(path)
    except ModelFileError as err:
        err.args = (err.cli_message,)
        raise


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
        from ..devices.polaris import emulated_tools

        return emulated_tools()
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


def write_json(path: str | Path, data: Any) -> Path:
    """Write plain data as indented JSON."""
    p = Path(path)
    p.write_text(json.dumps(data, indent=2, default=str) + "\n", encoding="utf-8")
    return p
