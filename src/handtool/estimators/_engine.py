"""Deferred fits: collect many torch fits, then train them together.

:func:`collect_fits` turns every torch estimator's ``fit`` inside the block
into a validated, recorded :class:`FitJob`; :func:`fit_pending` trains the
jobs. A search collects a whole grid (candidates x folds x seeds) this way,
through Pipelines and target transformers unchanged, and trains it in one
call, so the jobs can be grouped into stacked models.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, field
from typing import Any

__all__ = ["FitJob", "WarmStart", "collect_fits", "collecting", "fit_pending"]

_COLLECTING: ContextVar[list[FitJob] | None] = ContextVar(
    "handtool_collect_fits", default=None
)


@dataclass
class WarmStart:
    """What a warm-started fit continues from: weights and the curves so far."""

    weights: dict[str, Any]
    loss_curve: list[float]
    validation_loss_curve: list[float] | None
    n_epochs: int


@dataclass
class FitJob:
    """One recorded fit: the estimator and exactly what its ``fit`` would train on.

    ``fit_data`` and ``valid_data`` are ``(X, y)`` float32 arrays (for the
    LSTM: windows), ``seed`` drives init and dropout, ``order_seed`` the
    mini-batch order, ``max_epochs`` the epochs of this fit. ``error`` holds
    the exception of a failed job when :func:`fit_pending` ran with
    ``errors="record"``.
    """

    estimator: Any
    fit_data: tuple[Any, Any]
    valid_data: tuple[Any, Any] | None
    seed: int
    order_seed: int
    max_epochs: int
    warm: WarmStart | None = None
    error: BaseException | None = field(default=None, repr=False)

    @property
    def done(self) -> bool:
        """Whether the job has been trained (or has failed)."""
        return getattr(self.estimator, "_pending_fit_", None) is not self


def collecting() -> list[FitJob] | None:
    """The job list of the innermost :func:`collect_fits` block, or None outside one."""
    return _COLLECTING.get()


@contextmanager
def collect_fits() -> Iterator[list[FitJob]]:
    """Record the fits of torch estimators in the block instead of running them.

    Inside the block, ``fit`` (and ``partial_fit``) of a
    :class:`~handtool.estimators.DFNNRegressor` or
    :class:`~handtool.estimators.LSTMRegressor` checks its parameters and
    data as a real fit does (errors raise at once; ``n_features_in_`` and
    the like are set), records a :class:`FitJob` and returns the estimator
    untrained: its ``predict`` raises ``NotFittedError`` until
    :func:`fit_pending` has trained it. Pipelines and target transformers
    around it fit their other steps normally, so the job holds the data the
    network would have seen. Other estimators fit normally.

    Yields
    ------
    jobs : list of FitJob
        The jobs recorded in the block, in order.

    Examples
    --------
    >>> import numpy as np
    >>> from sklearn.pipeline import make_pipeline
    >>> from sklearn.preprocessing import StandardScaler
    >>> from handtool.estimators import DFNNRegressor, collect_fits, fit_pending
    >>> X = np.random.default_rng(0).normal(size=(60, 3)); y = X.sum(axis=1)
    >>> models = [make_pipeline(StandardScaler(), DFNNRegressor(
    ...     n_units=n, max_epochs=3, random_state=0)) for n in (4, 8)]
    >>> with collect_fits() as jobs:
    ...     for model in models:
    ...         _ = model.fit(X, y)
    >>> len(jobs)
    2
    >>> fit_pending(jobs)
    >>> models[1].predict(X[:2]).shape
    (2,)
    """
    jobs: list[FitJob] = []
    token = _COLLECTING.set(jobs)
    try:
        yield jobs
    finally:
        _COLLECTING.reset(token)


def fit_pending(
    jobs: Iterable[FitJob], *, errors: str = "raise", n_jobs: int | None = None
) -> None:
    """Train the jobs recorded by :func:`collect_fits`, many networks at once.

    Jobs of one kind (DFNN or LSTM) that share depth, input and output
    widths, activation, dropout, batch size, window length, device and
    whether they validate are trained together as one stacked model
    (:mod:`handtool.estimators._stacked`), narrower networks padded to the
    widest where a cost model says that is faster than a stack of their own; each network keeps its own data, order,
    validation set, early stopping and learning rate, and ends as its own
    fit would have ended it.

    Afterwards each job's estimator is exactly as if its own ``fit`` had run
    (weights, ``loss_curve_``, ``validation_loss_curve_``, ``n_epochs_``),
    and the Pipelines around it are usable. Jobs already trained are
    skipped. Jobs pickle with their estimators: pickle the outer estimators
    and the jobs in one object, train the jobs elsewhere, and send the outer
    estimators back.

    Parameters
    ----------
    jobs : iterable of FitJob
    errors : {"raise", "record"}, default="raise"
        ``"raise"``: the first failed job's exception propagates once the
        stack it was trained in is done (the other networks of that stack
        are fitted; later stacks may stay pending). ``"record"``: a failed
        job keeps its exception in ``job.error``, its estimator is left
        unfitted, and every other job trains.
    n_jobs : int or None, default=None
        Stacks trained at once in joblib's worker processes (each on one
        thread); None or 1 trains them one after the other here. Callbacks
        of :func:`~handtool.estimators.fit_progress` and ``verbose`` output
        only come from stacks trained here.
    """
    from ._stacked import stack_key

    if errors not in ("raise", "record"):
        raise ValueError(f"errors={errors!r}: use 'raise' or 'record'.")
    groups: dict[tuple, list[tuple[FitJob, Any]]] = {}
    for job in list(jobs):
        if job.done:
            continue
        spec = job.estimator._net_spec(job)
        device = str(job.estimator._torch_device())
        groups.setdefault(stack_key(spec, device), []).append((job, spec))
    stacks = [
        (key[-1], chunk)
        for key, members in groups.items()
        for chunk in _chunks(members)
    ]
    failed: list[BaseException] = []

    def install(chunk: list, results: list) -> None:
        for (job, _), result in zip(chunk, results, strict=True):
            try:
                job.estimator._install(job, result)
            except Exception as err:
                job.error = err
                failed.append(err)
        if failed and errors == "raise":
            raise failed[0]

    if n_jobs is None or n_jobs == 1 or len(stacks) < 2:
        for device, chunk in stacks:
            install(chunk, _train_stack(device, [spec for _, spec in chunk]))
        return
    from joblib import Parallel, delayed

    for chunk in (c for _, c in stacks):
        for _, spec in chunk:
            spec.on_epoch = None  # callbacks do not travel to the workers
    # Costliest stacks first, so that the last one to finish is a small one.
    stacks.sort(key=lambda s: -_stack_cost([sp for _, sp in s[1]]))
    out = Parallel(n_jobs=n_jobs)(
        delayed(_train_stack)(device, [spec for _, spec in chunk])
        for device, chunk in stacks
    )
    for (_, chunk), results in zip(stacks, out, strict=True):
        install(chunk, results)


def _train_stack(device: str, specs: list) -> list:
    from ._stacked import train_stack
    from ._torch_support import one_torch_thread

    with _one_blas_thread(), one_torch_thread():
        return train_stack(specs, device)


_CONTROLLER: list[Any] = []


def _one_blas_thread() -> Any:
    """numpy's BLAS on one thread (the study's small nets run faster so)."""
    if not _CONTROLLER:
        from threadpoolctl import ThreadpoolController

        _CONTROLLER.append(ThreadpoolController())  # finding the libraries is slow
    return _CONTROLLER[0].limit(limits=1, user_api="blas")


# Stacks: at most this many bytes of stacked training data (each network's
# rows are copied per epoch).
_STACK_BYTES = 256 * 2**20
# The cost model that decides which widths share a stack, per optimizer step
# of one thread (measured on a 2-core machine): a fixed overhead per layer
# (per layer and time step for the LSTM) plus each network's arithmetic at
# the stack's width. Padding a narrow network to a wide one costs the
# arithmetic of the wide one; a stack of its own costs another overhead.
# The DFNN's constants: a least-squares fit to the kernel's step times over
# depth 1, 3, 5 x width 10-80 x K = 1, 5, 10 (relative errors weighted
# equally). The grid of the benchmark groups more with them than with the
# last version's (150 us, 60 us, 8 GFLOP/s), and measured so its depth-2 and
# depth-3 stacks trained 9 % and 17 % faster.
_OVERHEAD_S = {"mlp": (2.2e-4, 0.45e-4), "lstm": (0.0, 1.5e-4)}
_FLOPS_PER_S = {"mlp": 11.6e9, "lstm": 8e9}


def _step_cost(specs: list[Any]) -> float:
    """Seconds per optimizer step of a stack of ``specs`` (the cost model)."""
    first = specs[0]
    width = max(s.n_units for s in specs)
    fixed, per_layer = _OVERHEAD_S.get(first.kind, _OVERHEAD_S["mlp"])
    if first.kind == "lstm":
        steps = first.X.shape[1]  # time steps of a window
        inner = 4 * width * (first.n_in + width)
        inner += (first.n_layers - 1) * 4 * width * 2 * width
        flops = 6 * first.batch_size * steps * (inner + width * first.n_out)
        overhead = fixed + per_layer * steps * first.n_layers
    else:
        inner = first.n_in * width + (first.n_layers - 1) * width * width
        flops = 6 * first.batch_size * (inner + width * first.n_out)
        overhead = fixed + per_layer * (first.n_layers + 1)
    rate = _FLOPS_PER_S.get(first.kind, _FLOPS_PER_S["mlp"])
    return overhead + len(specs) * flops / rate


def _stack_cost(specs: list[Any]) -> float:
    """Seconds to train a stack of ``specs`` (the cost model)."""
    steps = math.ceil(max(len(s.X) for s in specs) / specs[0].batch_size)
    return _step_cost(specs) * steps * max(s.max_epochs for s in specs)


def _chunks(members: list[tuple[FitJob, Any]]) -> Iterator[list[tuple[FitJob, Any]]]:
    """Split one group into stacks of widths worth padding together, of bounded memory.

    Widths are taken narrowest first; the networks of the next width join
    the stack when training them padded in it costs less (by
    :func:`_step_cost`) than training them as a stack of their own.
    """
    by_width: dict[int, list[tuple[FitJob, Any]]] = {}
    for member in sorted(members, key=lambda m: m[1].n_units):
        by_width.setdefault(member[1].n_units, []).append(member)
    chunk: list[tuple[FitJob, Any]] = []
    for group in by_width.values():
        if chunk:
            specs = [s for _, s in chunk]
            new = [s for _, s in group]
            merged = _step_cost(specs + new)
            if merged > _step_cost(specs) + _step_cost(new):
                yield chunk
                chunk = []
        for member in group:
            spec = member[1]
            if chunk:
                rows = max(len(s.X) for _, s in [*chunk, member])
                size = (len(chunk) + 1) * rows * (spec.n_in + spec.n_out) * 4 * 2
                if size > _STACK_BYTES:
                    yield chunk
                    chunk = []
            chunk.append(member)
    if chunk:
        yield chunk
