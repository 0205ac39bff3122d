"""The ``handtool`` command.

Each sub-command lives in its own private module that exposes
``register(subparsers)``; :func:`main` wires them up, turns handtool's errors
into one readable paragraph (a traceback only with ``--debug``) and returns
the exit status.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import textwrap
import warnings
from collections.abc import Iterator, Sequence
from typing import Any

from .. import __version__
from ..exceptions import HandtoolError

__all__ = ["build_parser", "error_paragraph", "main"]

_COMMAND_MODULES = (
    "_demo",
    "_devices",
    "_emulate",
    "_calibrate",
    "_record",
    "_recording",
    "_import",
    "_align",
    "_train",
    "_evaluate",
    "_sweep",
    "_reproduce",
    "_teleop",
    "_view",
    "_model",
)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every sub-command registered.

    Examples
    --------
    >>> parser = build_parser()
    >>> parser.parse_args(["demo", "--sessions", "4"]).sessions
    4
    """
    parser = argparse.ArgumentParser(
        prog="handtool",
        description="Learn how a surgeon's hand moves a surgical instrument, and drive it from a glove.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Run 'handtool <command> --help' for a command's options and an example.",
    )
    parser.add_argument(
        "--version", action="version", version=f"handtool {__version__}"
    )
    parser.add_argument(
        "--debug", action="store_true", help="show full tracebacks on errors"
    )
    subparsers = parser.add_subparsers(dest="command", metavar="<command>")
    import importlib

    for name in _COMMAND_MODULES:
        importlib.import_module(f"{__name__}.{name}").register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``handtool`` command; returns the exit status.

    An error is printed as one paragraph on stderr (a traceback only with
    ``--debug``): 1 for an error, 2 for no command (the help is printed),
    130 for Ctrl-C.

    Parameters
    ----------
    argv : sequence of str, optional
        The arguments after ``handtool`` (default: ``sys.argv[1:]``).

    Returns
    -------
    status : int

    Examples
    --------
    >>> main(["train", "--epochs", "0"])
    1
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        with _warnings_as_lines(args.command):
            return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (HandtoolError, OSError, ValueError, ImportError) as err:
        if args.debug:
            raise
        print(error_paragraph(args.command, err), file=sys.stderr)
        print("(run with --debug for the full traceback)", file=sys.stderr)
        return 1
    except EOFError as err:  # a prompt read an ended stdin
        if args.debug:
            raise
        from ._common import needs_terminal

        print(
            error_paragraph(args.command, needs_terminal(args.command)), file=sys.stderr
        )
        print("(run with --debug for the full traceback)", file=sys.stderr)
        del err
        return 1
    except Exception as err:
        if args.debug:
            raise
        print(error_paragraph(args.command, err), file=sys.stderr)
        print(
            "(an unexpected error: run with --debug for the full traceback, and "
            "please report it)",
            file=sys.stderr,
        )
        return 1


@contextlib.contextmanager
def _warnings_as_lines(command: str) -> Iterator[None]:
    """Print handtool's data warnings as one plain line each, every time."""
    from ..exceptions import DataWarning

    previous = warnings.showwarning

    def show(message: Any, category: Any, *args: Any, **kwargs: Any) -> None:
        if issubclass(category, DataWarning):
            print(
                textwrap.fill(f"handtool {command}: WARNING: {message}", width=100),
                file=sys.stderr,
            )
        else:
            previous(message, category, *args, **kwargs)

    with warnings.catch_warnings():
        warnings.simplefilter("always", DataWarning)
        warnings.showwarning = show
        yield


def error_paragraph(command: str, err: BaseException) -> str:
    """An error as one readable paragraph (a multi-line message keeps its lines).

    Examples
    --------
    >>> print(error_paragraph("train", ValueError("--epochs  0 must be  >= 1.")))
    handtool train: ValueError: --epochs 0 must be >= 1.
    """
    text = str(err) or repr(err)
    head = f"handtool {command}: {type(err).__name__}:"
    if "\n" in text.strip():
        first, rest = text.strip().split("\n", 1)
        return _fill(f"{head} {first}") + "\n" + rest
    return _fill(f"{head} {' '.join(text.split())}")


def _fill(text: str) -> str:
    # never break inside a flag (--trust-pickle) or a path
    return textwrap.fill(
        text, width=100, break_on_hyphens=False, break_long_words=False
    )
