"""What the handtool transformers share: float64 output and a fast stepper."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from sklearn.utils.validation import check_is_fitted


def input_feature_names(est: Any, input_features: Any) -> np.ndarray:
    """The input column names for ``get_feature_names_out``, checked against the fit.

    ``input_features`` must match ``feature_names_in_`` (when X had names)
    and have ``n_features_in_`` entries; ``None`` gives the fitted names, or
    ``x0, x1, ...`` when X had none.
    """
    names_in = getattr(est, "feature_names_in_", None)
    n = est.n_features_in_
    if input_features is None:
        if names_in is not None:
            return np.asarray(names_in, dtype=object)
        return np.asarray([f"x{i}" for i in range(n)], dtype=object)
    given = np.asarray(input_features, dtype=object)
    if names_in is not None and not np.array_equal(given, names_in):
        raise ValueError(
            f"input_features {list(given)[:4]!r}... are not the feature names "
            f"the transformer was fitted on ({list(names_in)[:4]!r}...); pass "
            "input_features=None to use those."
        )
    if len(given) != n:
        raise ValueError(
            f"input_features has {len(given)} names, but the transformer was "
            f"fitted on {n} columns."
        )
    return given


class StepperTransformerMixin:
    """Declares float64 output and builds ``_stepper_class(fitted)`` for ``make_stepper``.

    ``handtool.streaming.make_stepper`` calls ``_make_stepper()`` on each
    fitted step; the stepper's ``step(row)`` returns what ``transform`` would
    return for that one row.
    """

    _stepper_class: ClassVar[type[Any]]

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.transformer_tags.preserves_dtype = ["float64"]
        return tags

    def _make_stepper(self):
        """A one-row transform for the real-time loop (see handtool.streaming)."""
        check_is_fitted(self)
        return self._stepper_class(self)
