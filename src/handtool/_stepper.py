"""The stepper protocol, and the base of stateless steppers (base layer).

Here, below the estimators and transformers that implement it, so that they
need not import :mod:`handtool.streaming`, which composes them and exports
:class:`StepperProtocol`.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["Stateless", "StepperProtocol"]


@runtime_checkable
class StepperProtocol(Protocol):
    """One fitted estimator (or a target transformer's inverse) on one row.

    An estimator offers a fast path to
    :func:`~handtool.streaming.make_stepper` by a method
    ``_make_stepper()`` that returns such an object (a target transformer:
    ``_make_inverse_stepper()``, used by ``TransformedTargetRegressor``);
    :class:`~handtool.streaming.Stepper` chains one per Pipeline stage. ``step`` takes a 1-D
    float64 row and returns a 1-D array; it may return a buffer of its own
    that the next call overwrites (:meth:`~handtool.streaming.Stepper.step`
    copies the last
    stage's answer for the caller), so a stage allocates nothing. ``reset``
    forgets any state (a sequence model's) at a session's start. Optional
    integer attributes ``n_in`` and ``n_out`` give the widths when known.

    Examples
    --------
    >>> import numpy as np
    >>> class Double:
    ...     def __init__(self):
    ...         self._out = np.empty(2)
    ...     def step(self, row):
    ...         return np.multiply(row, 2.0, out=self._out)
    ...     def reset(self):
    ...         pass
    >>> isinstance(Double(), StepperProtocol)
    True
    """

    def step(self, row: np.ndarray) -> np.ndarray:
        """The stage's output for one row."""
        ...

    def reset(self) -> None:
        """Forget any state, at a session's start."""
        ...


class Stateless:
    """A stepper without state: :meth:`reset` has nothing to do."""

    def reset(self) -> None:
        """Stateless; nothing to reset."""
