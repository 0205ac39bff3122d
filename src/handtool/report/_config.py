"""StudyConfig: what the reproduction study computes, and how big it is."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from numbers import Integral
from typing import Any

from .._checks import check_number, check_numbers

__all__ = ["BASELINES", "StudyConfig"]

#: The baselines of Table 1, as :func:`handtool.estimators.make_baseline` names them.
BASELINES = ("tree", "svr", "linear", "mlp")


def _ints(name: str, value: Any) -> tuple[int, ...]:
    try:
        items = tuple(value)
    except TypeError:
        items = ()
    if not items or not all(
        isinstance(v, Integral) and not isinstance(v, bool) and v >= 1 for v in items
    ):
        raise ValueError(
            f"{name} must be a non-empty sequence of positive integers, got {value!r}."
        )
    return tuple(sorted({int(v) for v in items}))


@dataclass(frozen=True, kw_only=True)
class StudyConfig:
    """Sizes and choices of the reproduction study (:func:`run_study`).

    The default is the full study; :meth:`quick` is a small version for
    tests and a first look (seconds instead of minutes), :meth:`demo` the
    size ``handtool demo`` uses.

    Parameters
    ----------
    layers : sequence of int, default=(1, 2, 3, 4)
        Hidden layers ``l`` of the architecture sweep.
    units : sequence of int, default=(10, 20, 40, 80)
        Units per layer ``n`` of the sweep.
    max_epochs : int, default=200
        Training epochs of every network (DFNN, LSTM), as in the study.
    dfnn_params, lstm_params : dict, default={}
        Other constructor parameters of the networks (``lr``,
        ``batch_size``, ``sequence_length``...), for every fit.
    baselines : sequence of str, default=("tree", "svr", "linear", "mlp")
        The other models of Table 1.
    baseline_params : dict of str to dict, default={}
        Constructor parameters per baseline, e.g. ``{"tree": {"max_depth": 12}}``.
        The tree defaults to ``min_samples_leaf=5``.
    svr_max_rows : int or None, default=4000
        SVR's fit is quadratic in the rows: it is trained on at most this
        many training rows (evenly spaced); ``None`` for all.
    n_test_sessions : int, default=2
        Sessions held out for testing when the caller does not name them,
        spread evenly over the session order (with 6 sessions and 2 to test:
        the 2nd and the 6th), so that a test session's surgeon usually has
        other sessions in training; name ``test_sessions`` to hold out a
        whole surgeon.
    cv_folds : int, default=5
        Folds of the grouped cross-validation (GroupKFold over the training
        sessions) that chooses the architecture in the sweep; with fewer
        training sessions than that, one fold per training session (the
        report says how many were used).
    n_select : int, default=5
        Joints kept for the reduced-input networks (the study's five).
    n_components : int, default=5
        Principal components for the PCA networks.
    importance_repeats : int, default=5
        Shuffles per joint of the permutation importance.
    stretch_s : float, default=20.0
        Seconds of a held-out session shown as predicted against measured.
    random_split : float, default=0.2
        Test fraction of the study's random split.
    new_surgeon_seconds : sequence of float, default=(0, 15, 30, 60, 120)
        Seconds of a new surgeon's recording the report's "A new surgeon"
        section fine-tunes the DFNN on (and trains one afresh on); empty for
        none. Needs simulated data (the simulator draws the new surgeon).
    new_surgeon_test_s : float, default=56.0
        Seconds of the new surgeon's session the models are scored on.
    random_state : int, default=0
        Seeds every model and split.
    n_jobs : int or None, default=None
        Stacks of networks trained at once in joblib's worker processes
        (``-1``: every core; ``handtool reproduce`` uses -1), in the sweep
        and the final fits. Under ``joblib.parallel_config(backend="dask")``
        the sweep's chunks go to the dask cluster's workers.

    Examples
    --------
    >>> StudyConfig.quick().layers
    (1, 2)
    >>> StudyConfig(units=[40, 10]).units
    (10, 40)
    >>> StudyConfig(max_epochs=0)
    Traceback (most recent call last):
    ...
    ValueError: max_epochs=0 must be an integer >= 1.
    """

    layers: tuple[int, ...] = (1, 2, 3, 4)
    units: tuple[int, ...] = (10, 20, 40, 80)
    max_epochs: int = 200
    dfnn_params: dict[str, Any] = field(default_factory=dict)
    lstm_params: dict[str, Any] = field(default_factory=dict)
    baselines: tuple[str, ...] = BASELINES
    baseline_params: dict[str, dict[str, Any]] = field(default_factory=dict)
    svr_max_rows: int | None = 4000
    n_test_sessions: int = 2
    cv_folds: int = 5
    n_select: int = 5
    n_components: int = 5
    importance_repeats: int = 5
    stretch_s: float = 20.0
    random_split: float = 0.2
    new_surgeon_seconds: tuple[float, ...] = (0.0, 15.0, 30.0, 60.0, 120.0)
    new_surgeon_test_s: float = 56.0
    random_state: int = 0
    n_jobs: int | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "layers", _ints("layers", self.layers))
        object.__setattr__(self, "units", _ints("units", self.units))
        for name in (
            "max_epochs",
            "n_test_sessions",
            "cv_folds",
            "n_select",
            "n_components",
            "importance_repeats",
        ):
            check_number(name, getattr(self, name), low=1, inclusive=True, integer=True)
        check_number(
            "cv_folds",
            self.cv_folds,
            low=2,
            inclusive=True,
            integer=True,
            why="GroupKFold needs two folds",
        )
        if self.svr_max_rows is not None:
            check_number(
                "svr_max_rows",
                self.svr_max_rows,
                low=10,
                inclusive=True,
                integer=True,
                why="or None for all rows",
            )
        seconds = check_numbers(
            "new_surgeon_seconds",
            self.new_surgeon_seconds,
            inclusive=True,
            shape=(-1,),
            what="a sequence of seconds",
        )
        object.__setattr__(
            self, "new_surgeon_seconds", tuple(sorted({float(v) for v in seconds}))
        )
        check_number("new_surgeon_test_s", self.new_surgeon_test_s)
        check_number("stretch_s", self.stretch_s)
        check_number(
            "random_split",
            self.random_split,
            high=1,
            high_inclusive=False,
            what="a fraction",
        )
        from ..estimators import ESTIMATORS

        baselines = tuple(self.baselines)
        unknown = [b for b in baselines if b not in ESTIMATORS or b in ("dfnn", "lstm")]
        if unknown:
            raise ValueError(
                f"baselines {unknown!r} are not known; choose from {list(BASELINES)!r}."
            )
        object.__setattr__(self, "baselines", baselines)
        for name in ("dfnn_params", "lstm_params", "baseline_params"):
            object.__setattr__(self, name, dict(getattr(self, name)))

    @classmethod
    def quick(cls, **changes: Any) -> StudyConfig:
        """A small study: a 2 x 2 grid, 4 epochs, small baselines (seconds).

        Examples
        --------
        >>> StudyConfig.quick(max_epochs=2).max_epochs
        2
        """
        base = {
            "layers": (1, 2),
            "units": (8, 16),
            "max_epochs": 4,
            "lstm_params": {"sequence_length": 32, "burn_in": 8},
            "baseline_params": {"mlp": {"max_iter": 20}},
            "svr_max_rows": 400,
            "importance_repeats": 2,
            "stretch_s": 8.0,
            "n_test_sessions": 1,
            "new_surgeon_seconds": (0.0, 5.0, 10.0),
            "new_surgeon_test_s": 10.0,
        }
        return cls(**{**base, **changes})

    @classmethod
    def demo(cls, **changes: Any) -> StudyConfig:
        """The size ``handtool demo`` uses: a 2 x 3 grid, 30 epochs (minutes).

        Examples
        --------
        >>> StudyConfig.demo().units
        (10, 20, 40)
        """
        base = {
            "layers": (1, 2),
            "units": (10, 20, 40),
            "max_epochs": 30,
            "dfnn_params": {"batch_size": 64, "lr": 3e-3},
            "lstm_params": {"lr": 3e-3},
            "baseline_params": {"mlp": {"max_iter": 60}},
            "svr_max_rows": 2000,
            "importance_repeats": 3,
        }
        return cls(**{**base, **changes})

    def replace(self, **changes: Any) -> StudyConfig:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict[str, Any]:
        """Plain data, for the report's results file."""
        return dataclasses.asdict(self)
