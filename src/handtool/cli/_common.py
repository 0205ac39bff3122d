"""Pieces every sub-command shares: help text, progress, files, devices."""

from __future__ import annotations

import argparse
import json
import sys
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from .._checks import check_number
from .._json import json_default
from ..exceptions import HandtoolError

__all__ = [
    "LineProgress",
    "add_command",
    "at_least",
    "check_study_flags",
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
    if value is not None:
        try:
            check_number(flag, value, low=low, inclusive=True)
        except ValueError:
            raise ValueError(
                f"{flag} {value!r} must be >= {low:g}" + (f": {what}." if what else ".")
            ) from None
    return value


def check_study_flags(args: argparse.Namespace) -> None:
    """Check a sweep's sizes (``--layers``, ``--units``, ``--epochs``, ``--cv``,
    ``--n-jobs``) before any work starts, naming the flag; absent ones pass.

    Examples
    --------
    >>> check_study_flags(argparse.Namespace(layers=[1, 2], units=[10], epochs=5))
    >>> check_study_flags(argparse.Namespace(units=[10, 0]))
    Traceback (most recent call last):
    ...
    ValueError: --units 0 must be >= 1: each value is a count of units.
    >>> check_study_flags(argparse.Namespace(n_jobs=0))
    Traceback (most recent call last):
    ...
    ValueError: --n-jobs 0 starts no worker: give a count >= 1, or -1 for every core.
    """
    for flag, what in (("layers", "hidden layers"), ("units", "units")):
        for value in getattr(args, flag, None) or ():
            at_least(f"--{flag}", value, 1, f"each value is a count of {what}")
    at_least(
        "--epochs", getattr(args, "epochs", None), 1, "train for at least one epoch"
    )
    at_least(
        "--cv", getattr(args, "cv", None), 2, "GroupKFold needs at least two folds"
    )
    if getattr(args, "n_jobs", None) == 0:
        raise ValueError(
            "--n-jobs 0 starts no worker: give a count >= 1, or -1 for every core."
        )


def positive(flag: str, value: Any, what: str = "") -> Any:
    """Check that a numeric option is > 0 before any work starts; ``None`` passes.

    Examples
    --------
    >>> positive("--rate", 30.0, "Hz")
    30.0
    >>> positive("--hold", 0, "seconds")
    Traceback (most recent call last):
    ...
    ValueError: --hold 0 must be a positive number of seconds.
    """
    if value is not None:
        try:
            check_number(flag, value)
        except ValueError:
            raise ValueError(
                f"{flag} {value!r} must be a positive number"
                + (f" of {what}." if what else ".")
            ) from None
    return value


def progress(
    iterable: Any = None,
    *,
    total: float | None = None,
    desc: str = "",
    unit: str = "it",
    **kwargs: Any,
) -> Any:
    """Progress on stderr: a tqdm bar on a terminal, else a line every few seconds.

    Where stderr is a file or a pipe (a log, CI), a bar's carriage returns
    are noise, so a :class:`LineProgress` prints what runs, the time spent
    and an estimate of what is left, every 5 s. ``HANDTOOL_PROGRESS=1``
    shows the bar anyway, ``HANDTOOL_PROGRESS=0`` shows nothing.
    """
    import os

    from tqdm.auto import tqdm

    mode = os.environ.get("HANDTOOL_PROGRESS", "")
    if mode != "0" and mode != "1" and not sys.stderr.isatty():
        return LineProgress(iterable, total=total, desc=desc, unit=unit)
    return tqdm(
        iterable,
        total=total,
        desc=desc,
        unit=unit,
        file=sys.stderr,
        disable=mode == "0",
        **kwargs,
    )


def _duration(seconds: float) -> str:
    """``"42 s"``, ``"3 min 05 s"``, ``"1 h 02 min"``.

    Examples
    --------
    >>> _duration(42.4), _duration(185), _duration(3720)
    ('42 s', '3 min 05 s', '1 h 02 min')
    """
    s = round(seconds)
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


class LineProgress:
    """The part of tqdm's interface the commands use, as one line every few seconds.

    For a stderr that is a file or a pipe: each line says what runs
    (``desc``, the postfix), how far (``n/total unit``), the time spent and
    an estimate of the time left. A line is printed every ``interval``
    seconds while work goes on, whether or not it advanced, and once at the
    end.

    Examples
    --------
    >>> import io
    >>> out = io.StringIO()
    >>> with LineProgress(total=4, desc="sweep", unit="fit", file=out) as bar:
    ...     bar.set_postfix_str("dfnn l=1")
    ...     bar.update(2)
    >>> print(out.getvalue().splitlines()[-1])
    sweep: 2/4 fit in 0 s (dfnn l=1), stopped
    """

    def __init__(
        self,
        iterable: Any = None,
        *,
        total: float | None = None,
        desc: str = "",
        unit: str = "it",
        interval: float = 5.0,
        file: Any = None,
    ) -> None:
        import threading
        import time

        if total is None and iterable is not None and hasattr(iterable, "__len__"):
            total = len(iterable)
        self.iterable, self.total, self.desc, self.unit = iterable, total, desc, unit
        self.n = 0
        self.postfix = ""
        self.interval = interval
        self._file = file if file is not None else sys.stderr
        self._clock = time.monotonic
        self._start = self._clock()
        self._lock = threading.Lock()
        self._done = threading.Event()
        self._thread = threading.Thread(
            target=self._beat, name="handtool-progress", daemon=True
        )
        self._thread.start()

    def __iter__(self) -> Any:
        for item in self.iterable:
            yield item
            self.update(1)

    def __enter__(self) -> LineProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def update(self, n: float = 1) -> None:
        self.n += n

    def refresh(self) -> None:
        pass  # lines come on the beat, not on every change

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None:
        self.postfix = str(s)

    def set_description(self, desc: str = "", refresh: bool = True) -> None:
        self.desc = str(desc)

    def line(self, end: str = "") -> str:
        """The current line: what runs, how far, time spent and left."""
        elapsed = self._clock() - self._start
        done = f"{self.n:g}" + (f"/{self.total:g}" if self.total else "")
        text = f"{self.desc}: {done} {self.unit} in {_duration(elapsed)}"
        if self.postfix:
            text += f" ({self.postfix})"
        if end:
            return f"{text}, {end}"
        if self.total and 0 < self.n < self.total:
            left = elapsed / self.n * (self.total - self.n)
            text += f", about {_duration(left)} left"
        return text

    def _say(self, text: str) -> None:
        with self._lock:
            print(text, file=self._file, flush=True)

    def _beat(self) -> None:
        while not self._done.wait(self.interval):
            self._say(self.line())

    def close(self) -> None:
        if self._done.is_set():
            return
        self._done.set()
        self._thread.join()
        finished = self.total is not None and self.n >= self.total
        self._say(self.line("done" if finished else "stopped"))


# ---------------------------------------------------------------- files
def load_dataset(path: str | Path) -> Any:
    """A :class:`~handtool.dataset.Dataset` from a ``.npz`` (or ``.csv``) file, with a clear error."""
    from ..dataset import Dataset

    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(
            f"--data {str(path)!r}: no such file; make one with 'handtool align "
            "SESSION.mcap ... -o data.npz', or leave --data out to use the simulator."
        )
    if p.suffix.lower() == ".csv":
        try:
            return Dataset.from_csv(p)
        except (ValueError, UnicodeDecodeError) as err:
            raise ValueError(f"--data {str(path)!r}: {err}") from None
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
    if p.is_file():  # a device (/dev/stdout) or a folder is not replaced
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
