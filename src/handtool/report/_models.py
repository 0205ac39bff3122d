"""Building, fitting, timing and scoring the study's models.

:func:`fit_model`, :func:`predict_model`, :func:`timed_predict`,
:func:`step_time_us` and :func:`score` are public through
:mod:`handtool.report` (the command line's ``train`` and ``evaluate`` use
them); the rest is the study's own.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sklearn.compose import TransformedTargetRegressor

from ..estimators import (
    final_estimator,
    is_sequence_model,
    make_study_pipeline,
    session_indices,
)
from ..metrics import normalized_mse, r2_per_output, rmse_per_output
from ._config import StudyConfig

__all__ = [
    "build_model",
    "fit_model",
    "predict_model",
    "random_windows",
    "score",
    "sequence_length",
    "step_time_us",
    "timed_predict",
]

#: Display names of the models, as Table 1 prints them.
LABELS = {
    "dfnn": "DFNN",
    "lstm": "LSTM",
    "tree": "tree",
    "svr": "SVR",
    "linear": "linear",
    "mlp": "sklearn MLP",
}


def network_params(
    name: str, config: StudyConfig, layers: int | None, units: int | None
) -> dict[str, Any]:
    """Constructor parameters of a DFNN or LSTM for this study."""
    params: dict[str, Any] = {"max_epochs": config.max_epochs}
    params.update(config.dfnn_params if name == "dfnn" else config.lstm_params)
    if layers is not None:
        params["n_layers"] = int(layers)
    if units is not None:
        params["n_units"] = int(units)
    return params


def build_model(
    name: str,
    config: StudyConfig,
    *,
    layers: int | None = None,
    units: int | None = None,
    pca: int | None = None,
) -> TransformedTargetRegressor:
    """The study pipeline of one model (scaled inputs and targets)."""
    if name in ("dfnn", "lstm"):
        params = network_params(name, config, layers, units)
    else:
        params = dict(config.baseline_params.get(name, {}))
        if name == "tree":
            params.setdefault("min_samples_leaf", 5)
    random_state = None if name in ("linear", "svr") else config.random_state
    return make_study_pipeline(name, pca=pca, random_state=random_state, **params)


def sequence_length(model: Any) -> int:
    """Rows per training window of a sequence model in a study pipeline."""
    return int(final_estimator(model).sequence_length)


def fit_model(
    model: Any,
    X: NDArray[np.float64],
    y: NDArray[np.float64],
    groups: NDArray[np.int64] | None,
    *,
    max_rows: int | None = None,
) -> Any:
    """Fit, handing session ids to a sequence model; ``max_rows`` subsamples evenly."""
    if max_rows is not None and len(X) > max_rows and not is_sequence_model(model):
        keep = np.linspace(0, len(X) - 1, max_rows).round().astype(np.int64)
        X, y = X[keep], y[keep]
        groups = None if groups is None else groups[keep]
    if is_sequence_model(model):
        return model.fit(X, y, model__groups=groups)
    return model.fit(X, y)


def predict_model(
    model: Any, X: NDArray[np.float64], groups: NDArray[np.int64] | None
) -> NDArray[np.float64]:
    """Predict; a sequence model restarts its state at each session."""
    if is_sequence_model(model):
        return np.asarray(model.predict(X, groups=groups), dtype=np.float64)
    return np.asarray(model.predict(X), dtype=np.float64)


def timed_predict(
    model: Any, X: NDArray[np.float64], groups: NDArray[np.int64] | None
) -> tuple[NDArray[np.float64], float]:
    """Predict, and time the batch prediction: microseconds per row."""
    start = time.perf_counter()
    pred = predict_model(model, X, groups)
    return pred, 1e6 * (time.perf_counter() - start) / max(len(X), 1)


def step_time_us(model: Any, X: NDArray[np.float64], n_steps: int = 200) -> float:
    """Median one-row latency of the model's real-time stepper, microseconds."""
    from ..model_selection import StepTimeScorer

    return -StepTimeScorer(n_steps=n_steps, warmup=20)(model, X)


def random_windows(
    groups: NDArray[np.int64], length: int, test_size: float, random_state: int
) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """A random split of windows of ``length`` consecutive rows, for a sequence model.

    Each session is cut into windows of ``length`` rows in time order (a
    shorter remainder joins the window before it); a ``test_size`` fraction
    of all windows, drawn at random (at least one, and at least one left to
    train), is the test set. Returns the window of every row (an id unique
    across sessions, usable as ``groups``) and the mask of the test rows.
    """
    window = np.empty(len(groups), dtype=np.int64)
    n_windows = 0
    for rows in session_indices(groups, len(groups), owner="random_windows"):
        count = max(len(rows) // length, 1)
        local = np.minimum(np.arange(len(rows)) // length, count - 1)
        window[rows] = n_windows + local
        n_windows += count
    if n_windows < 2:
        raise ValueError(
            f"the data make {n_windows} window(s) of {length} rows; a random split "
            "of windows needs at least 2. Use more data or shorter windows."
        )
    n_test = min(max(round(test_size * n_windows), 1), n_windows - 1)
    test = np.random.RandomState(random_state).permutation(n_windows)[:n_test]
    return window, np.isin(window, test)


def score(y_true: NDArray[np.float64], y_pred: NDArray[np.float64]) -> dict[str, Any]:
    """Per-output RMSE and r2 (wrap-aware), and the mean normalised MSE."""
    return {
        "rmse": [float(v) for v in rmse_per_output(y_true, y_pred)],
        "r2": [float(v) for v in r2_per_output(y_true, y_pred)],
        "nmse": float(normalized_mse(y_true, y_pred)),
    }
