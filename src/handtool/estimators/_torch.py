"""What the torch estimators share: fit/partial_fit/deferred fits, the net, seeding.

The estimators keep plain hyperparameters on our class. ``fit`` validates
and prepares a :class:`~._engine.FitJob`, which the stacked engine
(:mod:`._engine`, :mod:`._stacked`) trains, alone or with many others;
the result is installed as a :class:`skorch.NeuralNetRegressor` holding the
trained module and the epoch history (``net_``) and a float64 predict
module. This module holds what that shares:

- the validation split is ours, seeded and shuffled (skorch's default holds
  out the first 20 % of rows unshuffled); ``validation=None`` trains on
  everything.
- float32 copies of X and y are made here; the estimators return float64.
- training and prediction run with one thread (:func:`one_torch_thread`,
  in :mod:`._torch_support` with the skorch net it installs).
- the seed drives init (``torch.manual_seed`` inside ``fork_rng``, so the
  caller's global torch generator is left as it was), the batch order, the
  dropout masks and the validation split.
- ``net_`` is a working skorch net (``net_.partial_fit`` trains with
  skorch's loop).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from numbers import Integral, Real
from typing import Any

import numpy as np
import torch
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.utils import check_random_state
from sklearn.utils.validation import check_is_fitted
from skorch.callbacks import (
    Callback,
    EarlyStopping,
)
from skorch.dataset import Dataset
from skorch.helper import predefined_split

from .._checks import Interval
from ._engine import FitJob, WarmStart, collecting
from ._stacked import NetResult, NetSpec
from ._torch_support import (
    _EPOCH_CALLBACKS,
    BatchIterator,
    _adam_kwargs,
    _EpochProgress,
    _Net,
    _StopOnNonFinite,
    one_torch_thread,
    predict_module,
)

__all__ = ["TorchRegressorBase"]

_MAX_SEED = np.iinfo(np.int32).max
_PREDICT_BATCH = 4096


class TorchRegressorBase(RegressorMixin, BaseEstimator):
    """Shared machinery of DFNNRegressor and LSTMRegressor (not public)."""

    _kernel: str  # which stacked kernel trains it: "mlp" or "lstm"

    _parameter_constraints: dict = {
        "n_layers": [Interval(Integral, 1, None, closed="left")],
        "n_units": [Interval(Integral, 1, None, closed="left")],
        "dropout": [Interval(Real, 0, 1, closed="left")],
        "lr": [Interval(Real, 0, None, closed="neither")],
        "max_epochs": [Interval(Integral, 1, None, closed="left")],
        "batch_size": [Interval(Integral, 1, None, closed="left")],
        "validation": [Interval(Real, 0, 1, closed="neither"), None],
        "early_stopping": ["boolean"],
        "patience": [Interval(Integral, 1, None, closed="left")],
        "random_state": ["random_state"],
        "device": [str],
        "verbose": ["verbose"],
        "warm_start": ["boolean"],
    }

    # -- fit, partial_fit, deferred fits ----------------------------------------

    def __sklearn_is_fitted__(self) -> bool:
        return hasattr(self, "_predict_module_") and not hasattr(self, "_pending_fit_")

    def _check_fitted(self) -> None:
        if hasattr(self, "_pending_fit_"):
            from sklearn.exceptions import NotFittedError

            raise NotFittedError(
                f"This {type(self).__name__} was fitted inside collect_fits() and "
                "is not trained yet; call handtool.estimators.fit_pending(jobs) "
                "first."
            )
        check_is_fitted(self)

    def _warm_state(self) -> WarmStart | None:
        """The fitted weights and curves to continue from, or None if unfitted."""
        if not self.__sklearn_is_fitted__():
            return None
        weights = {
            k: v.detach().to("cpu", torch.float32).numpy().copy()
            for k, v in self.net_.module_.state_dict().items()
        }
        valid = self.validation_loss_curve_
        return WarmStart(
            weights=weights,
            loss_curve=list(self.loss_curve_),
            validation_loss_curve=None if valid is None else list(valid),
            n_epochs=self.n_epochs_,
        )

    def _fit_or_defer(
        self, prepare: Callable[..., FitJob], *, incremental: bool
    ) -> TorchRegressorBase:
        """Run ``fit`` / ``partial_fit``: prepare the job, then train or record it.

        ``prepare(warm, incremental)`` validates parameters and data, sets
        the data-derived fitted attributes and returns the :class:`FitJob`.
        ``partial_fit`` and ``fit`` with ``warm_start=True`` continue from
        the current weights; a failed ``partial_fit`` check leaves the
        fitted model as it was, any other failure leaves nothing fitted.
        """
        warm = self._warm_state() if (incremental or self.warm_start) else None
        if not incremental:
            self._clear_fitted()
        try:
            job = prepare(warm, incremental)
        except BaseException:
            if not incremental:
                self._clear_fitted()
            raise
        for key in ("net_", "_predict_module_"):
            self.__dict__.pop(key, None)
        self._pending_fit_ = job
        jobs = collecting()
        if jobs is not None:
            jobs.append(job)
            return self
        self._train(job)
        return self

    def _job(
        self,
        X: np.ndarray,
        y: np.ndarray,
        *,
        y_1d: bool,
        warm: WarmStart | None,
        incremental: bool,
        unit: str = "rows",
    ) -> FitJob:
        """The job of validated float32 training data (rows, or the LSTM's windows).

        Holds out the validation split and sets ``n_outputs_`` (y's last
        axis) and whether predictions are 1-D.
        """
        seed = self._seed()
        train, valid = self._split(len(X), seed, unit=unit)
        if valid is None:
            fit_data, valid_data = (X, y), None
        else:
            fit_data, valid_data = (X[train], y[train]), (X[valid], y[valid])
        self._torch_device()
        self.n_outputs_ = y.shape[-1]
        self._y_1d_ = y_1d
        return FitJob(
            estimator=self,
            fit_data=fit_data,
            valid_data=valid_data,
            seed=seed,
            order_seed=self._order_seed(seed, warm),
            max_epochs=1 if incremental else self.max_epochs,
            warm=warm,
        )

    def _check_widths(
        self, warm: WarmStart | None, incremental: bool, n_in: int, n_out: int
    ) -> None:
        """Refuse to continue from a network of other input or output widths."""
        if incremental and warm is not None and n_out != self.n_outputs_:
            raise ValueError(
                f"y has {n_out} outputs, but {type(self).__name__} was fitted on "
                f"{self.n_outputs_}."
            )
        self._check_warm(warm, n_in, n_out)

    def _check_warm(self, warm: WarmStart | None, n_in: int, n_out: int) -> None:
        """Refuse to continue from weights of another input or output width."""
        if warm is None:
            return
        module, kwargs, _ = self._module_spec(n_in, n_out)
        with torch.device("meta"):
            shapes = {
                k: tuple(v.shape) for k, v in module(**kwargs).state_dict().items()
            }
        have = {k: tuple(np.shape(v)) for k, v in warm.weights.items()}
        if shapes != have:
            raise ValueError(
                f"warm_start=True continues from the fitted network, but it has "
                f"other shapes than {type(self).__name__}(n_layers={self.n_layers}, "
                f"n_units={self.n_units}) on {n_in} inputs and {n_out} outputs; "
                "fit with warm_start=False to start afresh."
            )

    def _order_seed(self, seed: int, warm: WarmStart | None) -> int:
        """The mini-batch order's seed: a continued fit draws fresh orders."""
        done = 0 if warm is None else warm.n_epochs
        return (seed + 1 + 1_000_003 * done) % _MAX_SEED

    def _train(self, job: FitJob) -> None:
        """Train one prepared job (through the engine, as a stack of one)."""
        from ._engine import fit_pending

        fit_pending([job])

    def _net_spec(self, job: FitJob) -> NetSpec:
        """The job as the stacked kernel's spec (:mod:`._stacked`)."""
        X, y = job.fit_data
        Xv, yv = job.valid_data if job.valid_data is not None else (None, None)
        return NetSpec(
            n_in=self.n_features_in_,
            n_out=self.n_outputs_,
            n_layers=self.n_layers,
            n_units=self.n_units,
            activation=getattr(self, "activation", "lstm"),
            dropout=float(self.dropout),
            lr=float(self.lr),
            batch_size=int(self.batch_size),
            max_epochs=job.max_epochs,
            early_stopping=bool(self.early_stopping),
            patience=int(self.patience),
            X=X,
            y=y,
            X_valid=Xv,
            y_valid=yv,
            init=self._init_weights(job),
            order_seed=job.order_seed,
            dropout_seed=(job.seed + 2) % _MAX_SEED,
            owner=type(self).__name__,
            kind=self._kernel,
            on_epoch=self._epoch_hook(job),
        )

    def _init_weights(self, job: FitJob) -> dict[str, np.ndarray]:
        """The weights a job starts from: warm ones, or the seeded torch init."""
        if job.warm is not None:
            return job.warm.weights
        module, module_kwargs, _ = self._module_spec(
            self.n_features_in_, self.n_outputs_
        )
        with self._seeded(job.seed, torch.device("cpu")):
            net = module(**module_kwargs)
        return {k: v.detach().numpy().copy() for k, v in net.state_dict().items()}

    def _epoch_hook(self, job: FitJob) -> Callable[..., None] | None:
        """The per-epoch call of a kernel fit: fit_progress callbacks, verbose table."""
        callbacks = _EPOCH_CALLBACKS.get()
        verbose = bool(self.verbose)
        if not callbacks and not verbose:
            return None
        has_valid = job.valid_data is not None

        def on_epoch(epoch: int, loss: float, vloss: float | None, dur: float):
            if verbose:
                if epoch == 1:
                    head = "  epoch    train_loss" + ("    valid_loss" * has_valid)
                    print(head + "     dur")
                    print(
                        "-------  ------------"
                        + ("  ------------" * has_valid)
                        + "  ------"
                    )
                row = f"{epoch:>7}  {loss:>12.4f}"
                if vloss is not None:
                    row += f"  {vloss:>12.4f}"
                print(row + f"  {dur:.4f}", flush=True)
            for callback in callbacks:
                callback(self, epoch, job.max_epochs, loss)

        return on_epoch

    def _install(self, job: FitJob, result: NetResult) -> None:
        """Make the estimator what its own fit would have made of ``result``."""
        try:
            if result.error is not None:
                raise result.error
            assert result.weights is not None
            net = self._build_net(result.weights, str(self._torch_device()))
            loss, valid = list(result.train_loss), result.valid_loss
            epochs = len(loss)
            for i in range(epochs):
                net.history.new_epoch()
                net.history.record("epoch", i + 1)
                net.history.record("train_loss", loss[i])
                if valid is not None:
                    net.history.record("valid_loss", valid[i])
                net.history.record("dur", result.durations[i])
                net.history.record("batches", [])
            warm = job.warm
            if warm is not None:
                loss = warm.loss_curve + loss
                if valid is not None:
                    before = warm.validation_loss_curve
                    valid = (before or [math.nan] * warm.n_epochs) + list(valid)
                epochs += warm.n_epochs
            self.loss_curve_ = loss
            self.validation_loss_curve_ = None if valid is None else list(valid)
            self.n_epochs_ = epochs
            del self._pending_fit_
            self.net_ = net
        except BaseException:
            self._clear_fitted()
            raise

    # -- fitting helpers --------------------------------------------------------

    def _clear_fitted(self) -> None:
        """Drop every fitted attribute, so a failed fit leaves nothing half-fitted."""
        for key in [
            k for k in vars(self) if k.endswith("_") and not k.startswith("__")
        ]:
            delattr(self, key)

    def _check_params(self) -> None:
        self._validate_params()
        if self.early_stopping and self.validation is None:
            raise ValueError(
                f"early_stopping=True needs a validation set to watch, but "
                f"validation={self.validation!r}; pass e.g. validation=0.1."
            )

    def _torch_device(self) -> torch.device:
        try:
            device = torch.device(self.device)
        except (RuntimeError, TypeError) as err:
            raise ValueError(
                f"device={self.device!r} is not a torch device; use 'cpu', 'cuda' "
                "or 'cuda:<index>'."
            ) from err
        if device.type == "cuda" and not torch.cuda.is_available():
            raise ValueError(
                f"device={self.device!r} but torch has no CUDA device here; use "
                "device='cpu' (a model trained on a GPU still loads on a CPU)."
            )
        if device.type == "mps" and not torch.backends.mps.is_available():
            raise ValueError(
                f"device={self.device!r} but MPS is not available; use 'cpu'."
            )
        return device

    def _seed(self) -> int:
        return int(check_random_state(self.random_state).randint(_MAX_SEED))

    @contextmanager
    def _seeded(self, seed: int, device: torch.device) -> Iterator[None]:
        """Seed torch inside ``fork_rng`` (the caller's generators are restored)."""
        kwargs: dict[str, Any] = {"devices": []}
        if device.type == "cuda":
            index = (
                device.index
                if device.index is not None
                else torch.cuda.current_device()
            )
            kwargs = {"devices": [index], "device_type": "cuda"}
        with torch.random.fork_rng(**kwargs), one_torch_thread():
            torch.manual_seed(seed)
            yield

    def _split(
        self, n: int, seed: int, unit: str = "rows"
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Shuffled train / validation indices (``validation`` of them held out)."""
        order = np.random.RandomState(seed).permutation(n)
        if self.validation is None:
            return np.sort(order), None
        n_valid = round(self.validation * n)
        if n_valid < 1 or n_valid >= n:
            raise ValueError(
                f"validation={self.validation!r} of {n} training {unit} leaves "
                f"{n_valid} for validation and {n - n_valid} for training; each "
                "needs at least one. Use more data or validation=None."
            )
        return np.sort(order[n_valid:]), np.sort(order[:n_valid])

    def _make_net(
        self,
        module: type[torch.nn.Module],
        module_kwargs: dict[str, Any],
        criterion: type[torch.nn.Module],
        *,
        seed: int,
        device: torch.device,
        valid: tuple[np.ndarray, np.ndarray] | None = None,
        max_epochs: int | None = None,
        fused: bool = True,
    ) -> _Net:
        epochs = self.max_epochs if max_epochs is None else max_epochs
        callbacks: list[tuple[str, Callback]] = [
            ("finite", _StopOnNonFinite(type(self).__name__, self.lr)),
            ("progress", _EpochProgress(self, epochs)),
        ]
        if self.early_stopping:
            callbacks.append(
                (
                    "early_stopping",
                    EarlyStopping(
                        monitor="valid_loss", patience=self.patience, load_best=True
                    ),
                )
            )
        dev = str(device)
        params = {f"module__{k}": v for k, v in module_kwargs.items()}
        if fused:
            adam = _adam_kwargs(device)
            params.update({f"optimizer__{k}": v for k, v in adam.items()})
        return _Net(
            module,
            criterion=criterion,
            optimizer=torch.optim.Adam,
            lr=self.lr,
            max_epochs=epochs,
            batch_size=self.batch_size,
            train_split=None if valid is None else predefined_split(Dataset(*valid)),
            iterator_train=BatchIterator,
            iterator_train__shuffle=True,
            iterator_train__seed=seed + 1,
            iterator_train__device=dev,
            iterator_valid=BatchIterator,
            iterator_valid__batch_size=_PREDICT_BATCH,
            iterator_valid__device=dev,
            callbacks=callbacks,
            device=dev,
            verbose=self.verbose,
            **params,
        )

    # -- persistence ------------------------------------------------------------

    def __getstate__(self):
        """Parameters, fitted attributes and the weights as float32 numpy arrays.

        The skorch net (and its optimizer, callbacks and history) is not
        part of the state: it is rebuilt from the weights on load, on the
        CPU where the saved ``device`` is not available here. So a pickle, a
        deepcopy and :func:`handtool.save_model` all hold plain data, and a
        model trained on a GPU loads on a CPU.
        """
        state = dict(super().__getstate__())
        net = state.pop("net_", None)
        state.pop("_predict_module_", None)
        if net is not None:
            state["_weights_"] = {
                k: v.detach().to("cpu", torch.float32).numpy().copy()
                for k, v in net.module_.state_dict().items()
            }
        return state

    def __setstate__(self, state):
        state = dict(state)
        weights = state.pop("_weights_", None)
        super().__setstate__(state)
        if weights is not None:
            self._restore_net(weights)

    def _restore_net(self, weights: dict[str, Any], device: str | None = None) -> None:
        """Rebuild ``net_`` and the predict module from a state dict (arrays or tensors)."""
        if device is None:
            device = self.device
            if torch.device(device).type == "cuda" and not torch.cuda.is_available():
                import warnings

                warnings.warn(
                    f"{type(self).__name__} was trained on device={self.device!r}, which "
                    "this machine lacks; it is loaded on the CPU (device='cpu').",
                    UserWarning,
                    stacklevel=3,
                )
                device = "cpu"
        self.device = device
        self.net_ = self._build_net(weights, device)

    def _build_net(self, weights: dict[str, Any], device: str) -> _Net:
        """A skorch net holding ``weights``; sets the float64 predict module too."""
        module, module_kwargs, criterion = self._module_spec(
            self.n_features_in_, self.n_outputs_
        )
        torch_device = torch.device(device)
        with self._seeded(0, torch_device):
            # It holds trained weights: no fused Adam (probing for it costs
            # seconds of imports on the first call).
            net = self._make_net(
                module,
                module_kwargs,
                criterion,
                seed=0,
                device=torch_device,
                fused=False,
            )
            net.initialize()
        net.module_.load_state_dict(
            {k: torch.as_tensor(np.asarray(v)) for k, v in weights.items()}
        )
        net.module_.eval()
        self._predict_module_ = predict_module(net.module_)
        return net

    # -- shared API -------------------------------------------------------------

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.target_tags.multi_output = True
        tags.target_tags.single_output = True
        tags.input_tags.allow_nan = False
        return tags
