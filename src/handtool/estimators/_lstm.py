"""LSTMRegressor: a causal, stateful LSTM over time-ordered rows."""

from __future__ import annotations

import warnings
from numbers import Integral

import numpy as np
import torch
from sklearn.utils.validation import validate_data

from .._checks import Interval
from ._modules import LSTMNet, MaskedMSELoss
from ._sequences import session_indices, training_windows
from ._steppers import LSTMStepper
from ._torch import TorchRegressorBase
from ._torch_support import one_torch_thread

__all__ = ["LSTMRegressor"]


class LSTMRegressor(TorchRegressorBase):
    """Causal, stateful LSTM regressor for time-ordered rows, one session at a time.

    ``X`` is 2-D, rows in time order; ``groups`` (session ids) say where one
    recording ends and the next begins, so no sequence crosses a session
    boundary. The prediction for row t uses rows <= t of its session only,
    with the state at zero at the session's first row. :meth:`predict` on a
    session equals feeding that session one row at a time to the stepper of
    :func:`handtool.streaming.make_stepper`, at a constant cost per step.

    Training: each session is cut into windows of ``sequence_length`` rows.
    The first window starts at the session's start from a zero state, as in
    prediction, and scores every row; each later window starts ``burn_in``
    rows before the first row it scores, so the state is warmed up on real
    data before the loss counts (truncated back-propagation through time with
    a burn-in). Every row is scored exactly once per epoch; windows are
    shuffled. The model therefore learns to rely on about ``sequence_length``
    rows of history, which is what it can use at prediction.

    Parameters
    ----------
    n_layers : int, default=2
        Stacked LSTM layers (the study's l).
    n_units : int, default=20
        Hidden units per layer (the study's n).
    sequence_length : int, default=64
        Rows per training window (the truncation length). A session shorter
        than this is one shorter window, every row of it scored.
    burn_in : int, default=16
        Leading rows of a window (other than a session's first) that only
        warm the state up; must be less than ``sequence_length``.
    dropout : float in [0, 1), default=0.0
        Dropout between stacked layers while training.
    lr : float, default=1e-3
        Adam learning rate (betas 0.9/0.999).
    max_epochs : int, default=200
        Passes over the training windows.
    batch_size : int, default=16
        Windows per mini-batch.
    validation : float in (0, 1) or None, default=None
        Fraction of the windows (shuffled, seeded) held out to report a
        validation loss each epoch.
    early_stopping : bool, default=False
        Stop when the validation loss has not improved for ``patience``
        epochs and restore the best weights. Needs ``validation``.
    patience : int, default=10
        Epochs without improvement before early stopping.
    random_state : int, RandomState instance or None, default=None
        Seeds init, window order and the validation split.
    device : str, default="cpu"
        Torch device to train on (``"cuda"`` for a GPU).
    verbose : int, default=0
        Print the per-epoch table (losses, seconds) when > 0.
    warm_start : bool, default=False
        When True, :meth:`fit` on a fitted model continues from its weights
        (``max_epochs`` more epochs, a fresh Adam) instead of a new
        initialisation: fine-tuning, e.g. on a new surgeon's data.

    Attributes
    ----------
    net_ : skorch.NeuralNetRegressor
        The fitted net; ``net_.module_`` is the torch module.
    n_features_in_ : int
    feature_names_in_ : ndarray of str
        Input column names, when X had them.
    n_outputs_ : int
    n_sessions_ : int
        Sessions seen in :meth:`fit`.
    loss_curve_ : list of float
    validation_loss_curve_ : list of float or None
    n_epochs_ : int

    Notes
    -----
    With metadata routing enabled (``sklearn.set_config(enable_metadata_routing=True)``),
    ``set_fit_request(groups=True)`` makes a Pipeline or ``GridSearchCV`` with
    ``GroupKFold`` pass the session ids to :meth:`fit`,
    ``set_predict_request(groups=True)`` passes them to :meth:`predict`, and
    ``set_score_request(groups=True)`` to :meth:`score` (which a search with
    the default scoring calls; sklearn insists that it be set either way).
    :class:`handtool.model_selection.SessionScorer` does the same for any
    scoring name.

    Examples
    --------
    >>> import numpy as np
    >>> from handtool.estimators import LSTMRegressor
    >>> rng = np.random.default_rng(0)
    >>> X = rng.normal(size=(300, 2))
    >>> groups = np.repeat([0, 1, 2], 100)
    >>> y = X[:, 0] + np.r_[0, X[:-1, 1]]  # depends on this row and the last
    >>> model = LSTMRegressor(n_units=8, sequence_length=20, burn_in=5,
    ...                       max_epochs=5, random_state=0)
    >>> model.fit(X, y, groups=groups).predict(X, groups=groups).shape
    (300,)
    """

    _kernel = "lstm"

    _parameter_constraints: dict = {
        **TorchRegressorBase._parameter_constraints,
        "sequence_length": [Interval(Integral, 1, None, closed="left")],
        "burn_in": [Interval(Integral, 0, None, closed="left")],
    }

    def __init__(
        self,
        *,
        n_layers=2,
        n_units=20,
        sequence_length=64,
        burn_in=16,
        dropout=0.0,
        lr=1e-3,
        max_epochs=200,
        batch_size=16,
        validation=None,
        early_stopping=False,
        patience=10,
        random_state=None,
        device="cpu",
        verbose=0,
        warm_start=False,
    ):
        self.n_layers = n_layers
        self.n_units = n_units
        self.sequence_length = sequence_length
        self.burn_in = burn_in
        self.dropout = dropout
        self.lr = lr
        self.max_epochs = max_epochs
        self.batch_size = batch_size
        self.validation = validation
        self.early_stopping = early_stopping
        self.patience = patience
        self.random_state = random_state
        self.device = device
        self.verbose = verbose
        self.warm_start = warm_start

    def fit(self, X, y, groups=None):
        """Train on time-ordered rows, one sequence per session.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            Rows in time order within each session.
        y : array-like of shape (n_samples,) or (n_samples, n_outputs)
            Targets of each row.
        groups : array-like of shape (n_samples,), default=None
            Session id of each row; ``None`` treats X as one session.

        Returns
        -------
        self : LSTMRegressor
            The fitted estimator.
        """
        return self._fit_or_defer(
            lambda warm, incremental: self._prepare(X, y, groups, warm, incremental),
            incremental=False,
        )

    def partial_fit(self, X, y, groups=None):
        """Train one more epoch on ``X, y``, from the current weights.

        Unfitted, this starts from a fresh initialisation. Adam starts afresh
        on every call; the curves and ``n_epochs_`` run on.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
        y : array-like of shape (n_samples,) or (n_samples, n_outputs)
        groups : array-like of shape (n_samples,), default=None
            Session id of each row; ``None`` treats X as one session.

        Returns
        -------
        self : LSTMRegressor
        """
        return self._fit_or_defer(
            lambda warm, incremental: self._prepare(X, y, groups, warm, incremental),
            incremental=True,
        )

    def _prepare(self, X, y, groups, warm, incremental):
        self._check_params()
        name = type(self).__name__
        if self.burn_in >= self.sequence_length:
            raise ValueError(
                f"burn_in={self.burn_in!r} must be less than "
                f"sequence_length={self.sequence_length!r}, or no row of a window "
                "is scored; lower burn_in."
            )
        X, y = validate_data(
            self,
            X,
            y,
            multi_output=True,
            y_numeric=True,
            dtype=np.float64,
            reset=not (incremental and warm is not None),
        )
        sessions = session_indices(groups, len(X), owner=name)
        y_1d = y.ndim == 1
        y2 = y.reshape(len(y), -1)
        self._check_widths(warm, incremental, X.shape[1], y2.shape[1])
        Xw, yw = training_windows(
            X.astype(np.float32),
            y2.astype(np.float32),
            sessions,
            self.sequence_length,
            self.burn_in,
        )
        job = self._job(
            Xw, yw, y_1d=y_1d, warm=warm, incremental=incremental, unit="windows"
        )
        self.n_sessions_ = len(sessions)
        return job

    def _module_spec(self, n_in, n_out):
        kwargs = {
            "n_in": n_in,
            "n_out": n_out,
            "n_layers": self.n_layers,
            "n_units": self.n_units,
            "dropout": self.dropout,
        }
        return LSTMNet, kwargs, MaskedMSELoss

    def predict(self, X, groups=None):
        """Predict every row, statefully from the start of its session.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            Rows in time order within each session.
        groups : array-like of shape (n_samples,), default=None
            Session id of each row (the state is reset at each session's
            first row); ``None`` treats X as one session.

        Returns
        -------
        y_pred : ndarray of float64, shape (n_samples,) or (n_samples, n_outputs)
        """
        self._check_fitted()
        X = validate_data(self, X, reset=False, dtype=np.float64)
        if groups is None and getattr(self, "n_sessions_", 1) > 1:
            warnings.warn(
                f"{type(self).__name__} was fitted on {self.n_sessions_} sessions but "
                f"predict got no groups, so all {len(X)} rows are taken as one "
                "session (the state runs on across session boundaries); pass "
                "groups=session_ids (in a pipeline with metadata routing off: "
                "model.predict(X, groups=g)).",
                UserWarning,
                stacklevel=2,
            )
        sessions = session_indices(groups, len(X), owner=type(self).__name__)
        out = np.empty((len(X), self.n_outputs_))
        module = self._predict_module_
        with one_torch_thread(), torch.no_grad():
            for rows in sessions:
                seq = torch.tensor(X[rows])[None]
                out[rows] = module(seq)[0].numpy()
        return out.ravel() if self._y_1d_ else out

    def score(self, X, y, sample_weight=None, groups=None):
        """R² of :meth:`predict` (with ``groups``) against ``y``.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
        y : array-like of shape (n_samples,) or (n_samples, n_outputs)
        sample_weight : array-like of shape (n_samples,), default=None
        groups : array-like of shape (n_samples,), default=None
            Session ids, as in :meth:`predict`.

        Returns
        -------
        score : float
        """
        from sklearn.metrics import r2_score

        return r2_score(y, self.predict(X, groups=groups), sample_weight=sample_weight)

    def _make_stepper(self):
        """A stateful one-row numpy LSTM step (see handtool.streaming)."""
        self._check_fitted()
        lstm = self._predict_module_.lstm
        layers = [
            tuple(
                getattr(lstm, f"{name}_l{k}").numpy()
                for name in ("weight_ih", "weight_hh", "bias_ih", "bias_hh")
            )
            for k in range(lstm.num_layers)
        ]
        head = self._predict_module_.head
        return LSTMStepper(layers, head.weight.numpy(), head.bias.numpy())
