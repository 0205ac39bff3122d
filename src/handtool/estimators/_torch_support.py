"""What the torch estimators run on: one torch thread, the predict module, the skorch net.

- training and prediction run with one thread (two threads make small
  nets slower) and restore the caller's setting afterwards
  (:func:`one_torch_thread`).
- predictions run through a float64 CPU copy of the trained module
  (:func:`predict_module`).
- :class:`BatchIterator` and the trimmed :class:`_Net` keep a fitted
  estimator's ``net_`` a working skorch net (``net_.partial_fit`` trains
  with skorch's loop); :func:`fit_progress` hands finished epochs to
  callbacks.
"""

from __future__ import annotations

import copy
import math
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from typing import Any

import torch
from skorch import NeuralNetRegressor
from skorch.callbacks import Callback, EpochTimer, PassthroughScoring, PrintLog

__all__ = [
    "BatchIterator",
    "fit_progress",
    "one_torch_thread",
    "predict_module",
]


class _OneThread:
    """Bookkeeping of :func:`one_torch_thread`, safe across threads.

    torch keeps its intra-op thread count per OS thread (OpenMP's and MKL's
    per-thread settings) and seeds a new thread from the value last set in
    any thread. So each thread sets one thread for itself, and a thread that
    starts while another is inside a block (a dask worker with
    ``processes=False``) would be seeded with 1 and keep it: it restores the
    process's setting from before the first block instead, which a lock and
    a count of the blocks running keep.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._running = 0  # blocks running, in every thread
        self._outside: int | None = None  # the setting before the first block
        self._local = threading.local()

    @contextmanager
    def __call__(self) -> Iterator[None]:
        local = self._local
        depth = getattr(local, "depth", 0)
        if depth == 0:
            with self._lock:
                before = torch.get_num_threads()
                if self._running == 0:
                    self._outside = before
                # A 1 read while another block runs may be that block's seed.
                seeded = self._running > 0 and before == 1
                local.restore = self._outside if seeded else before
                self._running += 1
            if before != 1:
                torch.set_num_threads(1)
        local.depth = depth + 1
        try:
            yield
        finally:
            local.depth = depth
            if depth == 0:
                with self._lock:
                    self._running -= 1
                    if local.restore != 1:
                        torch.set_num_threads(local.restore)


_ONE_THREAD = _OneThread()


def one_torch_thread():
    """Run the block with one torch thread, then restore the caller's setting.

    Two torch threads make the study's small networks slower, so the
    estimators fit and predict inside this block; nested blocks and blocks in
    several threads at once (joblib's threading backend, a dask cluster with
    ``processes=False``) each restore the setting from before, whatever the
    order in which they end.

    Returns
    -------
    context : context manager

    Examples
    --------
    >>> import torch
    >>> from handtool.estimators import one_torch_thread
    >>> before = torch.get_num_threads()
    >>> with one_torch_thread():
    ...     torch.get_num_threads()
    1
    >>> torch.get_num_threads() == before
    True
    """
    return _ONE_THREAD()


def predict_module(module: torch.nn.Module) -> torch.nn.Module:
    """A float64 CPU copy of a trained module, in eval mode, without gradients.

    Predictions run through it: float64 makes them independent of the batch
    size (float32 GEMMs of different shapes round differently, so one row
    alone and the same row in a batch would disagree in the 7th digit), and a
    CPU copy pickles and loads on any machine, whatever trained the net.
    """
    out = copy.deepcopy(module).to(device="cpu", dtype=torch.float64).eval()
    out.requires_grad_(False)
    return out


class BatchIterator:
    """Mini-batches sliced from two tensors; skorch's ``iterator_train/valid``.

    Parameters
    ----------
    dataset : skorch.dataset.Dataset
        Holds ``X`` and ``y`` (``y`` may be None at prediction) as arrays or
        tensors whose first axis runs over samples.
    batch_size : int
    shuffle : bool, default=False
        Draw a fresh permutation every pass (every epoch).
    seed : int or None, default=None
        Seed of the permutation generator.
    device : str, default="cpu"
        Where the tensors live; they are moved there once, not per batch.
    """

    def __init__(
        self,
        dataset: Any,
        *,
        batch_size: int,
        shuffle: bool = False,
        seed: int | None = None,
        device: str = "cpu",
    ) -> None:
        X, y = dataset.X, dataset.y
        self.X = torch.as_tensor(X, device=device)
        self.y = None if y is None else torch.as_tensor(y, device=device)
        self.batch_size = int(batch_size)
        self.shuffle = shuffle
        self._generator = torch.Generator()
        if seed is not None:
            self._generator.manual_seed(int(seed))

    def __len__(self) -> int:
        return math.ceil(len(self.X) / self.batch_size)

    def __iter__(self):
        n, bs = len(self.X), self.batch_size
        if self.shuffle:
            order = torch.randperm(n, generator=self._generator).to(self.X.device)
            for start in range(0, n, bs):
                idx = order[start : start + bs]
                yield self.X[idx], None if self.y is None else self.y[idx]
        else:
            for start in range(0, n, bs):
                stop = start + bs
                yield self.X[start:stop], None if self.y is None else self.y[start:stop]


class _Net(NeuralNetRegressor):
    """skorch's regressor with three per-batch costs taken out.

    - ``module.train()`` walks every submodule on every batch; the modules
      skip it when the mode is already right (``_modules.ModeOnce``).
    - skorch's default callbacks (epoch timer, print log) run on every batch
      even when nothing is printed; keep the ones that are read.
    - ``train_step`` wraps the step in an optimizer closure and notifies
      ``on_grad_computed`` with a generator over the parameters; Adam needs
      no closure and none of our callbacks listens to that event, so the
      step is the plain ``zero_grad / forward / loss / backward / step``
      (skorch's documented way to override it).
    """

    def get_default_callbacks(self):
        # Only what is read: the losses, and the epoch table when verbose.
        # Every callback is called three times per batch.
        callbacks = [
            ("train_loss", PassthroughScoring(name="train_loss", on_train=True))
        ]
        if self.train_split is not None:
            callbacks.append(("valid_loss", PassthroughScoring(name="valid_loss")))
        if self.verbose:
            callbacks = [
                ("epoch_timer", EpochTimer()),
                *callbacks,
                ("print_log", PrintLog()),
            ]
        return callbacks

    def train_step(self, batch, **fit_params):
        self.optimizer_.zero_grad()
        step = self.train_step_single(batch, **fit_params)
        self.optimizer_.step()
        return step


class _StopOnNonFinite(Callback):
    """Raise as soon as an epoch's training loss is NaN or infinite."""

    def __init__(self, owner: str, lr: float) -> None:
        self.owner = owner
        self.lr = lr

    def on_epoch_end(self, net, **kwargs) -> None:
        loss = float(net.history[-1, "train_loss"])
        if not math.isfinite(loss):
            raise FloatingPointError(
                f"{self.owner} training diverged: the training loss is {loss!r} at "
                f"epoch {len(net.history)}. Lower lr (now {self.lr!r}) or scale X "
                "and y (StandardScaler in a Pipeline, TransformedTargetRegressor "
                "for y)."
            )


_EPOCH_CALLBACKS: ContextVar[tuple[Callable[..., Any], ...]] = ContextVar(
    "handtool_epoch_callbacks", default=()
)


@contextmanager
def fit_progress(callback: Callable[..., Any]) -> Iterator[None]:
    """Call ``callback`` after every epoch of the torch estimators fitted in the block.

    ``callback(estimator, epoch, max_epochs, train_loss)`` runs at the end of
    each training epoch of a :class:`~handtool.estimators.DFNNRegressor` or
    :class:`~handtool.estimators.LSTMRegressor` fitted inside the block (in
    this thread; a fit in another process or thread is not seen): a progress
    bar, a log line. ``handtool train`` draws its bar with it. (For the
    epoch table on stdout, pass ``verbose=1`` to the estimator instead.)

    Parameters
    ----------
    callback : callable

    Yields
    ------
    None
        The block runs with ``callback`` installed; it is removed on exit.

    Examples
    --------
    >>> import numpy as np
    >>> from handtool.estimators import DFNNRegressor, fit_progress
    >>> X = np.random.default_rng(0).normal(size=(40, 2)); y = X[:, 0]
    >>> seen = []
    >>> with fit_progress(lambda est, epoch, total, loss: seen.append((epoch, total))):
    ...     _ = DFNNRegressor(max_epochs=3, random_state=0).fit(X, y)
    >>> seen
    [(1, 3), (2, 3), (3, 3)]
    """
    token = _EPOCH_CALLBACKS.set((*_EPOCH_CALLBACKS.get(), callback))
    try:
        yield
    finally:
        _EPOCH_CALLBACKS.reset(token)


class _EpochProgress(Callback):
    """Hands each finished epoch to the :func:`fit_progress` callbacks."""

    def __init__(self, owner: Any, max_epochs: int) -> None:
        self.owner = owner
        self.max_epochs = max_epochs

    def on_epoch_end(self, net, **kwargs) -> None:
        callbacks = _EPOCH_CALLBACKS.get()
        if not callbacks:
            return
        loss = float(net.history[-1, "train_loss"])
        for callback in callbacks:
            callback(self.owner, len(net.history), self.max_epochs, loss)


def _adam_kwargs(device: torch.device) -> dict[str, Any]:
    """The study's Adam (betas 0.9/0.999), fused where torch supports it."""
    probe = torch.zeros(1, device=device, requires_grad=True)
    try:
        torch.optim.Adam([probe], fused=True)
    except (RuntimeError, TypeError, ValueError):
        return {}
    return {"fused": True}
