"""Output files that appear whole or not at all (private, base layer).

A command that fails leaves no partial output: a file is written under a
hidden temporary name in its own folder (so the rename stays on one file
system) and renamed to its name only once it is complete.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

__all__ = ["commit_staged", "discard_staged", "staged_path", "written_whole"]


def staged_path(path: str | os.PathLike[str]) -> Path:
    """Where ``path`` is written until it is complete.

    A hidden name beside it (``.stem.<pid>.partial.suffix``, the suffix
    kept for writers that add one); ``path`` itself when
    it is something other than a regular file that already exists (a
    device such as ``/dev/null``, a FIFO), which is written in place.

    Examples
    --------
    >>> name = staged_path("out/log.json").name
    >>> name.startswith(".log."), name.endswith(".partial.json")
    (True, True)
    >>> str(staged_path("/dev/null"))
    '/dev/null'
    """
    p = Path(path)
    if p.exists() and not p.is_file():
        return p
    return p.with_name(f".{p.stem}.{os.getpid()}.partial{p.suffix}")


def commit_staged(staged: Path, path: str | os.PathLike[str]) -> None:
    """Give the complete file its name (replacing an existing one)."""
    if staged != Path(path):
        os.replace(staged, path)


def discard_staged(staged: Path, path: str | os.PathLike[str]) -> None:
    """Delete what was written of a file that will not be complete."""
    if staged != Path(path):
        with contextlib.suppress(FileNotFoundError):
            staged.unlink()


@contextlib.contextmanager
def written_whole(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Write ``path`` through a staged name: renamed when the block succeeds, deleted if it fails.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> with tempfile.TemporaryDirectory() as d:
    ...     out = pathlib.Path(d) / "a.txt"
    ...     try:
    ...         with written_whole(out) as tmp:
    ...             _ = tmp.write_text("half")
    ...             raise OSError("disk full")
    ...     except OSError:
    ...         pass
    ...     with written_whole(out) as tmp:
    ...         _ = tmp.write_text("whole")
    ...     sorted(p.name for p in pathlib.Path(d).iterdir()), out.read_text()
    (['a.txt'], 'whole')
    """
    staged = staged_path(path)
    try:
        yield staged
        commit_staged(staged, path)
    finally:
        discard_staged(staged, path)
