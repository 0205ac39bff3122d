"""Weights-only save/load and ONNX export of the fitted torch estimators."""

from __future__ import annotations

import copy
import json
import logging
import os
import pickle
import warnings
from numbers import Integral
from typing import Any

import numpy as np
import torch
from sklearn.utils.validation import check_is_fitted

from ._dfnn import DFNNRegressor
from ._lstm import LSTMRegressor
from ._modules import LSTMStep

__all__ = ["export_onnx", "load_weights", "save_weights"]

_FORMAT = "handtool.estimators.weights/1"
_CLASSES = {cls.__name__: cls for cls in (DFNNRegressor, LSTMRegressor)}
_FITTED = (
    "n_features_in_",
    "feature_names_in_",
    "n_outputs_",
    "n_sessions_",
    "loss_curve_",
    "validation_loss_curve_",
    "n_epochs_",
    "_y_1d_",
)


def _check_torch_estimator(estimator, what: str) -> None:
    if type(estimator).__name__ not in _CLASSES or not isinstance(
        estimator, tuple(_CLASSES.values())
    ):
        raise TypeError(
            f"{what} takes a fitted DFNNRegressor or LSTMRegressor, got "
            f"{type(estimator).__name__!r}; save a Pipeline with handtool.save_model."
        )
    check_is_fitted(estimator)


def save_weights(estimator, path: str | os.PathLike) -> None:
    """Save a fitted DFNN/LSTM as weights plus JSON, loadable without pickle.

    The file holds the module's ``state_dict`` (CPU tensors), the
    constructor parameters and the fitted attributes as JSON strings, so
    :func:`load_weights` reads it with ``torch.load(weights_only=True)``: no
    code is executed on load, unlike a pickle.

    Parameters
    ----------
    estimator : DFNNRegressor or LSTMRegressor
        A fitted estimator (for a whole Pipeline use :func:`handtool.save_model`).
    path : str or path-like
        Where to write (conventionally ``*.pt``).

    Examples
    --------
    >>> import numpy as np, tempfile, os
    >>> from handtool.estimators import DFNNRegressor, load_weights, save_weights
    >>> X = np.random.default_rng(0).normal(size=(50, 3)); y = X.sum(axis=1)
    >>> model = DFNNRegressor(max_epochs=2, random_state=0).fit(X, y)
    >>> path = os.path.join(tempfile.mkdtemp(), "dfnn.pt")
    >>> save_weights(model, path)
    >>> bool(np.array_equal(load_weights(path).predict(X), model.predict(X)))
    True
    """
    _check_torch_estimator(estimator, "save_weights")
    params = estimator.get_params()
    seed = params["random_state"]
    if isinstance(seed, Integral) and not isinstance(seed, bool):
        params["random_state"] = int(seed)  # a numpy integer seed is kept, as int
    elif seed is not None:
        params["random_state"] = (
            None  # a RandomState instance is not data; the fit is done
        )
    fitted: dict[str, Any] = {}
    for key in _FITTED:
        if hasattr(estimator, key):
            value = getattr(estimator, key)
            fitted[key] = value.tolist() if isinstance(value, np.ndarray) else value
    state = {
        k: v.detach().to("cpu", torch.float32).clone()
        for k, v in estimator.net_.module_.state_dict().items()
    }
    try:
        blob = {
            "format": _FORMAT,
            "class": type(estimator).__name__,
            "params": json.dumps(params),
            "fitted": json.dumps(fitted),
            "state_dict": state,
        }
    except TypeError as err:
        raise TypeError(
            f"save_weights stores parameters as JSON, but {params!r} has a value "
            "JSON cannot hold; use handtool.save_model instead."
        ) from err
    torch.save(blob, path)


def load_weights(path: str | os.PathLike, *, device: str = "cpu"):
    """Load an estimator written by :func:`save_weights`, on any machine.

    Parameters
    ----------
    path : str or path-like
    device : str, default="cpu"
        Device of the rebuilt net (and of any further training); a model
        trained on a GPU loads on a CPU.

    Returns
    -------
    estimator : DFNNRegressor or LSTMRegressor
        Fitted, predicting exactly as the saved one did.

    Examples
    --------
    >>> import numpy as np, tempfile, os
    >>> from handtool.estimators import LSTMRegressor, load_weights, save_weights
    >>> X = np.random.default_rng(0).normal(size=(40, 2)); y = X[:, 0]
    >>> model = LSTMRegressor(n_units=4, sequence_length=10, burn_in=2,
    ...                       max_epochs=1, random_state=0).fit(X, y)
    >>> path = os.path.join(tempfile.mkdtemp(), "lstm.pt")
    >>> save_weights(model, path)
    >>> loaded = load_weights(path, device="cpu")
    >>> loaded.n_units, bool(np.array_equal(loaded.predict(X), model.predict(X)))
    (4, True)
    """
    not_weights = (
        f"{os.fspath(path)!r} is not a handtool weights file (expected format "
        f"{_FORMAT!r}); write one with handtool.estimators.save_weights"
    )
    try:
        with warnings.catch_warnings():
            # another program's pickle: the ValueError below says what it is
            warnings.filterwarnings("ignore", "Detected pickle protocol", UserWarning)
            blob = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise
    except (
        pickle.UnpicklingError,
        EOFError,
        KeyError,
        RuntimeError,
        ValueError,
    ) as err:
        # torch reads anything else as a broken pickle or zip archive
        raise ValueError(
            f"{not_weights} (torch cannot read it: {type(err).__name__})."
        ) from err
    if not isinstance(blob, dict) or blob.get("format") != _FORMAT:
        raise ValueError(f"{not_weights}.")
    cls = _CLASSES.get(blob["class"])
    if cls is None:
        raise ValueError(
            f"{os.fspath(path)!r} holds an unknown class {blob['class']!r}."
        )
    params = json.loads(blob["params"])
    estimator = cls(**params)
    fitted = json.loads(blob["fitted"])
    for key, value in fitted.items():
        if key == "feature_names_in_":
            value = np.asarray(value, dtype=object)
        setattr(estimator, key, value)
    estimator._restore_net(blob["state_dict"], device=device)
    return estimator


def export_onnx(estimator, path: str | os.PathLike, *, check: bool = True) -> str:
    """Export a fitted DFNN, or one step of a fitted LSTM, to ONNX (float32).

    Needs the ``onnx`` extra (``pip install handtool[onnx]``).

    - DFNN: input ``X`` (batch, n_features) -> output ``y`` (batch, n_outputs).
    - LSTM: one step, inputs ``x`` (1, n_features), ``h`` and ``c``
      (n_layers, 1, n_units), zero at a session's start -> outputs ``y``
      (1, n_outputs), ``h_out``, ``c_out`` (feed them back as the next
      ``h``, ``c``).

    Parameters
    ----------
    estimator : DFNNRegressor or LSTMRegressor
        Fitted.
    path : str or path-like
        Where to write the ``.onnx`` file.
    check : bool, default=True
        When onnxruntime is installed, run the exported graph on random
        input and raise if it differs from torch by more than 1e-4.

    Returns
    -------
    path : str

    Examples
    --------
    >>> import numpy as np, tempfile, os
    >>> import onnxruntime
    >>> from handtool.estimators import DFNNRegressor, export_onnx
    >>> X = np.random.default_rng(0).normal(size=(50, 3)); y = X.sum(axis=1)
    >>> model = DFNNRegressor(max_epochs=1, random_state=0).fit(X, y)
    >>> path = export_onnx(model, os.path.join(tempfile.mkdtemp(), "dfnn.onnx"))
    >>> session = onnxruntime.InferenceSession(path, providers=["CPUExecutionProvider"])
    >>> (out,) = session.run(None, {"X": X[:2].astype(np.float32)})
    >>> bool(np.allclose(out.ravel(), model.predict(X[:2]), atol=1e-4))
    True
    """
    _check_torch_estimator(estimator, "export_onnx")
    try:
        import onnx  # noqa: F401
        import onnxscript  # noqa: F401
    except ImportError as err:
        raise ImportError(
            "export_onnx needs onnx and onnxscript: pip install 'handtool[onnx]'"
        ) from err
    module = copy.deepcopy(estimator._predict_module_).to(torch.float32).eval()
    path = os.fspath(path)
    n_in = estimator.n_features_in_
    if isinstance(estimator, LSTMRegressor):
        lstm = module.lstm
        shape = (lstm.num_layers, 1, lstm.hidden_size)
        module = LSTMStep(module).eval()
        args = (torch.zeros(1, n_in), torch.zeros(shape), torch.zeros(shape))
        names = {
            "input_names": ["x", "h", "c"],
            "output_names": ["y", "h_out", "c_out"],
        }
        dynamic = None
    else:
        args = (torch.zeros(2, n_in),)
        names = {"input_names": ["X"], "output_names": ["y"]}
        dynamic = {"X": {0: torch.export.Dim("batch")}}
    onnx_logger = logging.getLogger("torch.onnx")
    level = onnx_logger.level
    onnx_logger.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(
                module,
                args,
                path,
                dynamo=True,
                dynamic_shapes=dynamic,
                verbose=False,
                **names,
            )
    finally:
        onnx_logger.setLevel(level)
    if check:
        _check_onnx(module, path, args, names["input_names"])
    return path


def _check_onnx(module, path: str, args, input_names) -> None:
    try:
        import onnxruntime
    except ImportError:
        return
    rng = np.random.default_rng(0)
    feeds = {
        name: rng.normal(size=tuple(a.shape)).astype(np.float32)
        for name, a in zip(input_names, args, strict=True)
    }
    if len(input_names) == 1:  # the DFNN: try another batch size than exported
        feeds["X"] = rng.normal(size=(5, args[0].shape[1])).astype(np.float32)
    session = onnxruntime.InferenceSession(path, providers=["CPUExecutionProvider"])
    got = session.run(None, feeds)
    with torch.no_grad():
        want = module(*(torch.from_numpy(v) for v in feeds.values()))
    want = want if isinstance(want, tuple) else (want,)
    for g, w in zip(got, want, strict=True):
        err = float(np.max(np.abs(g - w.numpy())))
        if not err <= 1e-4:
            raise RuntimeError(
                f"the ONNX graph at {path!r} differs from torch by {err:.3g}; "
                "please report this with your torch and onnx versions."
            )
