"""What the handtool transformers share: float64 output and a fast stepper."""

from __future__ import annotations

from typing import Any, ClassVar

from sklearn.utils.validation import check_is_fitted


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
