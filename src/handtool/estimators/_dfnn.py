"""DFNNRegressor: the study's deep feed-forward network as an sklearn regressor."""

from __future__ import annotations

import numpy as np
import torch
from sklearn.utils.validation import validate_data

from .._checks import StrOptions
from ._modules import ACTIVATIONS, MLP
from ._steppers import MLPStepper
from ._torch import TorchRegressorBase
from ._torch_support import one_torch_thread

__all__ = ["DFNNRegressor"]


class DFNNRegressor(TorchRegressorBase):
    """Deep feed-forward network (``n_layers`` x ``n_units``) trained with Adam on MSE.

    The study's DFNN as a scikit-learn regressor: plain hyperparameters here,
    trained (float32) by handtool's stacked kernel (manual gradients and one
    flat Adam, on numpy on a CPU; see :func:`~handtool.estimators.fit_pending`
    for many fits at once), the trained module kept in a
    :class:`skorch.NeuralNetRegressor` as ``net_``. Multi-output ``y``. :meth:`predict` runs a float64 CPU copy of
    the trained module, so a row gives the same prediction alone or in a batch,
    and equals the real-time stepper of :func:`handtool.streaming.make_stepper`. The study normalised inputs
    and outputs: put a :class:`~sklearn.preprocessing.StandardScaler` in front
    and wrap the Pipeline in a
    :class:`~sklearn.compose.TransformedTargetRegressor`, or use
    :func:`~handtool.estimators.make_study_pipeline`, which does both.

    Parameters
    ----------
    n_layers : int, default=2
        Number of hidden layers (the study's l).
    n_units : int, default=20
        Units per hidden layer (the study's n).
    activation : {"relu", "tanh", "sigmoid", "identity"}, default="relu"
        Hidden-layer activation.
    dropout : float in [0, 1), default=0.0
        Dropout after every hidden activation while training.
    lr : float, default=1e-3
        Adam learning rate (betas 0.9/0.999, the study's defaults).
    max_epochs : int, default=200
        Passes over the training data.
    batch_size : int, default=32
        Rows per mini-batch (shuffled every epoch).
    validation : float in (0, 1) or None, default=None
        Fraction of the rows (shuffled, seeded) held out to report a
        validation loss each epoch; ``None`` trains on every row.
    early_stopping : bool, default=False
        Stop when the validation loss has not improved for ``patience``
        epochs and restore the best weights. Needs ``validation``.
    patience : int, default=10
        Epochs without improvement before early stopping.
    random_state : int, RandomState instance or None, default=None
        Seeds weight init, batch order and the validation split; the same
        value gives the same predictions.
    device : str, default="cpu"
        Torch device to train on (``"cuda"`` for a GPU). Prediction runs
        where the model was loaded; a GPU-trained model loads on a CPU.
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
        Number of input columns seen in :meth:`fit`.
    feature_names_in_ : ndarray of str
        Input column names, when X had them.
    n_outputs_ : int
        Number of targets.
    loss_curve_ : list of float
        Training loss per epoch.
    validation_loss_curve_ : list of float or None
        Validation loss per epoch (``None`` without ``validation``).
    n_epochs_ : int
        Epochs actually run (fewer than ``max_epochs`` after early stopping).

    See Also
    --------
    LSTMRegressor : The recurrent peer, with the same ``n_layers``/``n_units``.
    make_study_pipeline : Scaling, target handling and the model in one line.

    Examples
    --------
    >>> import numpy as np
    >>> from handtool.estimators import DFNNRegressor
    >>> rng = np.random.default_rng(0)
    >>> X = rng.normal(size=(200, 3))
    >>> y = np.c_[X[:, 0] - X[:, 1], X[:, 2] ** 2]
    >>> model = DFNNRegressor(n_layers=2, n_units=16, lr=1e-2, max_epochs=30,
    ...                       random_state=0)
    >>> model.fit(X, y).predict(X[:2]).shape
    (2, 2)
    >>> bool(model.score(X, y) > 0.8)
    True
    """

    _kernel = "mlp"

    _parameter_constraints: dict = {
        **TorchRegressorBase._parameter_constraints,
        "activation": [StrOptions(set(ACTIVATIONS))],
    }

    def __init__(
        self,
        *,
        n_layers=2,
        n_units=20,
        activation="relu",
        dropout=0.0,
        lr=1e-3,
        max_epochs=200,
        batch_size=32,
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
        self.activation = activation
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

    def fit(self, X, y):
        """Train the network.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
            Inputs, e.g. the 15 joint angles in degrees (scaled in a Pipeline).
        y : array-like of shape (n_samples,) or (n_samples, n_outputs)
            Targets, e.g. roll, pitch, yaw, jaw in degrees.

        Returns
        -------
        self : DFNNRegressor
            The fitted estimator.
        """
        return self._fit_or_defer(
            lambda warm, incremental: self._prepare(X, y, warm, incremental),
            incremental=False,
        )

    def partial_fit(self, X, y):
        """Train one more epoch on ``X, y``, from the current weights.

        Unfitted, this starts from a fresh initialisation. Adam starts afresh
        on every call (its moments are not part of the model); the curves
        and ``n_epochs_`` run on from the previous calls.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
        y : array-like of shape (n_samples,) or (n_samples, n_outputs)

        Returns
        -------
        self : DFNNRegressor
        """
        return self._fit_or_defer(
            lambda warm, incremental: self._prepare(X, y, warm, incremental),
            incremental=True,
        )

    def _prepare(self, X, y, warm, incremental):
        self._check_params()
        X, y = validate_data(
            self,
            X,
            y,
            multi_output=True,
            y_numeric=True,
            dtype=np.float64,
            reset=not (incremental and warm is not None),
        )
        y_1d = y.ndim == 1
        X32 = np.array(X, dtype=np.float32, order="C")
        y32 = np.array(y.reshape(len(y), -1), dtype=np.float32, order="C")
        self._check_widths(warm, incremental, X32.shape[1], y32.shape[1])
        return self._job(X32, y32, y_1d=y_1d, warm=warm, incremental=incremental)

    def _module_spec(self, n_in, n_out):
        kwargs = {
            "n_in": n_in,
            "n_out": n_out,
            "n_layers": self.n_layers,
            "n_units": self.n_units,
            "activation": self.activation,
            "dropout": self.dropout,
        }
        return MLP, kwargs, torch.nn.MSELoss

    def predict(self, X):
        """Predict the targets.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)

        Returns
        -------
        y_pred : ndarray of float64, shape (n_samples,) or (n_samples, n_outputs)
            1-D when the model was fitted on a 1-D ``y``.
        """
        self._check_fitted()
        X = validate_data(self, X, reset=False, dtype=np.float64)
        with one_torch_thread(), torch.no_grad():
            out = self._predict_module_(torch.tensor(X)).numpy()
        return out.ravel() if self._y_1d_ else out

    def _make_stepper(self):
        """A one-row numpy forward pass of the fitted net (see handtool.streaming)."""
        self._check_fitted()
        linears = self._predict_module_.linears()
        return MLPStepper(
            [lin.weight.numpy() for lin in linears],
            [lin.bias.numpy() for lin in linears],
            self.activation,
        )
