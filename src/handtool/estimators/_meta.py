"""What the estimators, the stepper, the search and the report ask of a model (private).

One place for the questions several modules ask: is metadata routing on,
which regressor ends a TransformedTargetRegressor / Pipeline, and does a
model (or anything it wraps) read rows as time-ordered sessions.
"""

from __future__ import annotations

from inspect import signature
from typing import Any

import sklearn
from sklearn.compose import TransformedTargetRegressor
from sklearn.pipeline import Pipeline

__all__ = [
    "contains_sequence_model",
    "final_estimator",
    "is_sequence_model",
    "routing_enabled",
]


def routing_enabled() -> bool:
    """Whether scikit-learn's metadata routing is on (``set_config``)."""
    return bool(sklearn.get_config().get("enable_metadata_routing", False))


def final_estimator(model: Any) -> Any:
    """The regressor at the end of a TransformedTargetRegressor / Pipeline.

    Fitted parts where they exist (``regressor_``), the templates otherwise.
    """
    while True:
        if isinstance(model, TransformedTargetRegressor):
            model = getattr(model, "regressor_", model.regressor)
        elif isinstance(model, Pipeline):
            model = model.steps[-1][1]
        else:
            return model


def _reads_sessions(est: Any) -> bool:
    """A sequence model itself: handtool's LSTM, or a ``predict(X, groups)``."""
    from ._lstm import LSTMRegressor

    if isinstance(est, LSTMRegressor):
        return True
    predict = getattr(est, "predict", None)
    if predict is None or isinstance(est, type):
        return False
    try:
        return "groups" in signature(predict).parameters
    except (TypeError, ValueError):
        return False


def is_sequence_model(model: Any) -> bool:
    """Whether the model's regressor reads rows as time-ordered sessions.

    Such a model takes session ids at fit and predict (``groups``), and its
    prediction for a row depends on the rows before it in its session.
    """
    return _reads_sessions(final_estimator(model))


def contains_sequence_model(est: Any, _seen: set[int] | None = None) -> bool:
    """Whether ``est`` is, or wraps at any depth, a sequence model.

    Walks the estimator's attributes (parameters and fitted parts: a
    search's ``best_estimator_``, an ensemble's ``estimators_``, Pipeline
    steps), so a model that calls an LSTM's ``predict`` from inside is found.
    """
    seen = set() if _seen is None else _seen
    if id(est) in seen:
        return False
    seen.add(id(est))
    if isinstance(est, list | tuple):
        return any(contains_sequence_model(v, seen) for v in est)
    if isinstance(est, dict):
        return any(contains_sequence_model(v, seen) for v in est.values())
    if not hasattr(est, "get_params") or isinstance(est, type):
        return False
    if _reads_sessions(est):
        return True
    return any(contains_sequence_model(v, seen) for v in vars(est).values())
