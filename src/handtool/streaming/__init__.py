"""Real-time steppers: a fitted model as a one-sample function.

:func:`make_stepper` turns a fitted estimator or a whole fitted Pipeline
(``JointAngles -> StandardScaler -> selector -> PCA -> regressor -> target
inverse transform``) into a :class:`Stepper` with ``step(row) -> y`` and
``reset()``. A step gives the same numbers as ``predict`` (to 1e-5; the
LSTM's state carries over from step to step, so stepping a session equals
``predict`` on that session). ``step(row)`` returns a new array, so
``[stepper.step(r) for r in rows]`` keeps every answer;
``step(row, out=buf)`` writes into ``buf`` and allocates no array in the
built-in stages. :func:`make_glove_stepper` steps a joint-angle model on the
glove's raw frames (48 quaternion columns), with the session's static pose,
as ``handtool teleop`` does.

:class:`StepperProtocol` is what an estimator that wants a fast path
returns from ``est._make_stepper()`` (a target transformer from
``_make_inverse_stepper()``, for ``TransformedTargetRegressor``).
"""

from .._stepper import StepperProtocol
from ._core import Stepper, make_stepper
from ._glove import make_glove_stepper

__all__ = ["Stepper", "StepperProtocol", "make_glove_stepper", "make_stepper"]
