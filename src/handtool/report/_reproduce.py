"""reproduce: simulate (or load) the data, run the study, write the report."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..dataset import Dataset
from ..datasets import make_hand_tool_dataset
from ._config import StudyConfig
from ._study import StudyResults, run_study
from ._write import write_report

__all__ = ["reproduce", "study_dataset"]


def study_dataset(*, quick: bool = False, random_state: int = 0) -> Dataset:
    """The simulator's stand-in for the study's recordings.

    Six sessions of 56 s by three surgeons at 30 Hz (about 10,000 rows, as
    in the study); ``quick``: four sessions of 15 s.

    Examples
    --------
    >>> study_dataset(quick=True).n_sessions
    4
    """
    if quick:
        return make_hand_tool_dataset(
            n_sessions=4, duration_s=15.0, random_state=random_state
        )
    return make_hand_tool_dataset(
        n_sessions=6, duration_s=56.0, random_state=random_state
    )


def reproduce(
    dataset: Dataset | str | Path | None = None,
    out_dir: str | Path = "report",
    *,
    quick: bool = False,
    config: StudyConfig | None = None,
    test_sessions: list[int | str] | None = None,
    figures: bool = True,
    progress: bool | Callable[..., Any] = True,
    preamble: str = "",
) -> tuple[StudyResults, Path]:
    """The study, end to end: data, analyses, report.

    Parameters
    ----------
    dataset : Dataset, path or None, default=None
        The data: a :class:`~handtool.dataset.Dataset`, a file written by
        :meth:`Dataset.save` (e.g. by ``handtool align``), or ``None`` for the
        simulator (:func:`study_dataset`).
    out_dir : str or Path, default="report"
        Where ``report.md``, the figures and ``results.json`` go.
    quick : bool, default=False
        A small study (:meth:`StudyConfig.quick`, and small simulated data
        when ``dataset`` is None): seconds instead of minutes.
    config : StudyConfig, optional
        Overrides ``quick``.
    test_sessions, figures, progress, preamble : optional
        See :func:`run_study` and :func:`write_report`.

    Returns
    -------
    results : StudyResults
    path : Path
        The Markdown report.

    Examples
    --------
    >>> import tempfile
    >>> data = make_hand_tool_dataset(n_sessions=3, duration_s=8.0, random_state=0)
    >>> config = StudyConfig.quick(layers=[1], units=[4], max_epochs=1, baselines=["linear"])
    >>> with tempfile.TemporaryDirectory() as d:
    ...     results, path = reproduce(data, d, config=config, figures=False, progress=False)
    ...     path.name, "Table 1" in path.read_text()
    ('report.md', True)
    """
    if dataset is None:
        seed = config.random_state if config is not None else 0
        dataset = study_dataset(quick=quick, random_state=seed)
    elif isinstance(dataset, str | Path):
        dataset = Dataset.load(dataset)
    if config is None:
        config = StudyConfig.quick() if quick else StudyConfig()
    results = run_study(
        dataset, config=config, test_sessions=test_sessions, progress=progress
    )
    path = write_report(results, out_dir, figures=figures, preamble=preamble)
    return results, path
