"""Real-time steppers: a fitted model as a one-sample function.

:func:`make_stepper` turns a fitted estimator or a whole fitted Pipeline
(``JointAngles -> StandardScaler -> selector -> PCA -> regressor -> target
inverse transform``) into a :class:`Stepper` with ``step(row) -> y`` and
``reset()``. A step gives the same numbers as ``predict`` (to 1e-5; the
LSTM's state carries over from step to step, so stepping a session equals
``predict`` on that session) and allocates no array on the hot path.
:func:`make_glove_stepper` steps a joint-angle model on the glove's raw
frames (48 quaternion columns), with the session's static pose, as
``handtool teleop`` does.

The protocol, for estimators that want a fast path: ``est._make_stepper()``
returns an object with ``step(row: 1-D float64 ndarray) -> 1-D ndarray``
(it may return an internal buffer, overwritten by the next call) and
``reset()``; optional ``n_in`` / ``n_out`` say its widths. A target
transformer may also offer ``_make_inverse_stepper()`` for
``TransformedTargetRegressor``.
"""

from ._core import Stepper, make_stepper
from ._glove import make_glove_stepper

__all__ = ["Stepper", "make_glove_stepper", "make_stepper"]
