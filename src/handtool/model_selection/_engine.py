"""The training engine's batch interface, or plain fits until it is there.

Temporary: ``handtool.estimators`` gets ``collect_fits`` and ``fit_pending``
from the engine's landing; before it, every fit inside ``collect_fits`` runs
at once (no pending jobs), which is the search's fallback anyway.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

try:
    from ..estimators import collect_fits, fit_pending
except ImportError:  # pragma: no cover - until the engine lands

    @contextmanager
    def collect_fits() -> Iterator[list[Any]]:  # type: ignore[misc]
        yield []

    def fit_pending(jobs: list[Any], *, errors: str = "raise") -> None:  # type: ignore[misc]
        if jobs:
            raise RuntimeError("no training engine to fit pending jobs")


__all__ = ["collect_fits", "fit_pending"]
