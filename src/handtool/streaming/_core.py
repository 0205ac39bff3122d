"""make_stepper: a fitted estimator or Pipeline as a one-row function."""

from __future__ import annotations

import math

import numpy as np
from sklearn.compose import TransformedTargetRegressor
from sklearn.model_selection._search import BaseSearchCV
from sklearn.multioutput import MultiOutputRegressor
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import FunctionTransformer
from sklearn.utils.validation import check_is_fitted

from .._stepper import Stateless
from ..estimators import contains_sequence_model, session_indices
from ._builtin import builtin_inverse_stepper, builtin_stepper

__all__ = ["Stepper", "make_stepper"]

OWN, BUILTIN, FALLBACK = "own", "built-in", "fallback"


class _Fallback(Stateless):
    """Calls ``transform``/``predict``/``inverse_transform`` on a (1, n) view of the row.

    Refuses an estimator that wraps a sequence model (an LSTM inside an
    ensemble, a chain, a search fitted without refit...): its ``predict`` on
    one row would start the sequence afresh at every step.
    """

    def __init__(self, est, method: str, name: str = ""):
        if contains_sequence_model(est):
            raise TypeError(
                f"stage {name!r}: {type(est).__name__} wraps a sequence model "
                "(an LSTMRegressor, or a model that takes session ids at predict), "
                f"and calling its {method} on one row at a time would restart the "
                "sequence's state at every step. Step the sequence model itself, "
                "or a Pipeline / TransformedTargetRegressor around it (for a "
                "fitted search: its best_estimator_)."
            )
        self._fn = getattr(est, method)
        self.n_in = getattr(est, "n_features_in_", None)
        self.n_out = None

    def step(self, row: np.ndarray) -> np.ndarray:
        return np.asarray(self._fn(row.reshape(1, -1)), dtype=np.float64).reshape(-1)


class _MultiOutput:
    """One single-output stepper per target (MultiOutputRegressor)."""

    def __init__(self, steppers):
        self._steppers = list(steppers)
        self._calls = tuple(s.step for s in self._steppers)
        self._out = np.empty(len(self._steppers))
        self.n_in = getattr(self._steppers[0], "n_in", None)
        self.n_out = len(self._steppers)

    def reset(self) -> None:
        for s in self._steppers:
            s.reset()

    def step(self, row: np.ndarray) -> np.ndarray:
        out = self._out
        for i, call in enumerate(self._calls):
            out[i] = call(row)[0]
        return out


def _is_skip(step) -> bool:
    return step is None or (isinstance(step, str) and step == "passthrough")


def _label(name: str, est) -> str:
    """A stage's name: its Pipeline path, or for a top-level one its class, lowercased."""
    return name.rstrip(".") or type(est).__name__.lower()


def _single(est, name: str, method: str):
    name = _label(name, est)
    if hasattr(est, "_make_stepper"):
        return [(name, est, OWN, est._make_stepper())]
    check_is_fitted(est)
    builtin = builtin_stepper(est)
    if builtin is not None:
        return [(name, est, BUILTIN, builtin)]
    return [(name, est, FALLBACK, _Fallback(est, method, name))]


def _forward(est, name: str, *, final: bool):
    """Stages of ``est`` used as a transformer (final=False) or the predictor."""
    if isinstance(est, BaseSearchCV):
        # A fitted search predicts with its refitted best estimator: step that.
        check_is_fitted(est)
        if not hasattr(est, "best_estimator_"):
            raise ValueError(
                f"{type(est).__name__} was fitted with refit=False, so it has no "
                "model to step; refit the best candidate (refit=True, or the name "
                "of the score to refit on) or pass a fitted estimator."
            )
        return _forward(est.best_estimator_, name, final=final)
    if isinstance(est, Pipeline):
        stages = []
        steps = est.steps
        for step_name, step in steps[:-1]:
            if not _is_skip(step):
                stages += _forward(step, f"{name}{step_name}", final=False)
        last_name, last = steps[-1]
        if not _is_skip(last):
            stages += _forward(
                last, f"{name}{last_name}", final=final and hasattr(last, "predict")
            )
        return stages
    if isinstance(est, TransformedTargetRegressor):
        check_is_fitted(est)
        return _forward(est.regressor_, f"{name}regressor.", final=True) + _inverse(
            est.transformer_, f"{name}transformer"
        )
    if isinstance(est, MultiOutputRegressor):
        check_is_fitted(est)
        label = _label(name, est)
        subs = [
            _single(e, f"{label}[{i}]", "predict")[0]
            for i, e in enumerate(est.estimators_)
        ]
        kind = FALLBACK if any(s[2] == FALLBACK for s in subs) else BUILTIN
        return [(label, est, kind, _MultiOutput(s[3] for s in subs))]
    return _single(est, name, "predict" if final else "transform")


def _inverse(est, name: str):
    """Stages of ``est.inverse_transform`` (a TransformedTargetRegressor's transformer_)."""
    if isinstance(est, Pipeline):
        stages = []
        for step_name, step in reversed(est.steps):
            if not _is_skip(step):
                stages += _inverse(step, f"{name}.{step_name}")
        return stages
    if (
        type(est) is FunctionTransformer
        and est.func is None
        and est.inverse_func is None
    ):
        return []  # the identity TransformedTargetRegressor uses without a transformer
    if hasattr(est, "_make_inverse_stepper"):
        return [(name, est, OWN, est._make_inverse_stepper())]
    builtin = builtin_inverse_stepper(est)
    if builtin is not None:
        return [(name, est, BUILTIN, builtin)]
    return [(name, est, FALLBACK, _Fallback(est, "inverse_transform", name))]


class Stepper:
    """A fitted model as a one-row function: ``step(row) -> prediction``.

    Made by :func:`make_stepper`; holds one stage per Pipeline step. Each
    stage writes into its own preallocated buffer; :meth:`step` returns a
    copy of the last one (``step(row, out=buf)`` writes it into ``buf``
    instead, allocating nothing, except in stages listed as slower in the
    repr, which call the estimator's ``transform``/``predict`` on a (1, n)
    row).

    Attributes
    ----------
    n_features_in_ : int
        Width of the rows :meth:`step` takes.
    n_outputs_ : int or None
        Width of what it returns, when known before the first step.
    stages : list of tuple
        ``(name, estimator, kind, stepper)`` per stage; kind is ``"own"``
        (the estimator's ``_make_stepper``), ``"built-in"`` or ``"fallback"``.

    Examples
    --------
    >>> import numpy as np
    >>> from sklearn.decomposition import PCA
    >>> from sklearn.pipeline import make_pipeline
    >>> from sklearn.svm import SVR
    >>> from handtool.streaming import make_stepper
    >>> rng = np.random.default_rng(0)
    >>> X, y = rng.normal(size=(60, 4)), rng.normal(size=60)
    >>> stepper = make_stepper(make_pipeline(PCA(2), SVR()).fit(X, y))
    >>> stepper.slow_stages
    ['svr']
    >>> stepper.run(X[:3]).shape
    (3, 1)
    """

    def __init__(self, stages, *, n_features_in, check_input=True):
        self.stages = list(stages)
        self.n_features_in_ = n_features_in
        self.n_outputs_ = (
            getattr(self.stages[-1][3], "n_out", None) if self.stages else n_features_in
        )
        self._calls = tuple(s.step for *_, s in self.stages)
        self._check = bool(check_input)
        self._shape = (n_features_in,)
        self._sum = np.add.reduce

    @property
    def slow_stages(self) -> list[str]:
        """Names of the stages that fall back to ``transform``/``predict`` calls."""
        return [name for name, _, kind, _ in self.stages if kind == FALLBACK]

    def _coerce(self, row) -> np.ndarray:
        arr = np.asarray(row, dtype=np.float64)
        if arr.shape != self._shape:
            raise ValueError(
                f"step() takes one row of n_features_in_={self.n_features_in_} values "
                f"(a 1-D array), got an array of shape {arr.shape!r}; "
                + _which_stepper(arr.shape, self.n_features_in_)
            )
        return np.ascontiguousarray(arr)

    def step(self, row, out: np.ndarray | None = None) -> np.ndarray:
        """Predict one row.

        Parameters
        ----------
        row : ndarray of shape (n_features,)
            One sample of ``n_features_in_`` values, float64 (other dtypes are
            converted).
        out : ndarray of shape (n_outputs,), optional
            Where to write the prediction, for a caller who allocates nothing
            per step (a control loop); by default a new array is returned.

        Returns
        -------
        y : ndarray of shape (n_outputs,)
            A new array, or ``out``; the next step never changes it.

        Examples
        --------
        >>> import numpy as np
        >>> from sklearn.linear_model import LinearRegression
        >>> from handtool.streaming import make_stepper
        >>> X = np.arange(8.0).reshape(4, 2)
        >>> stepper = make_stepper(LinearRegression().fit(X, X.sum(axis=1)))
        >>> [float(y[0]) for y in [stepper.step(r) for r in X]]
        [1.0, 5.0, 9.0, 13.0]
        >>> buf = np.empty(1)
        >>> stepper.step(X[0], out=buf) is buf
        True
        """
        if self._check:
            if (
                type(row) is not np.ndarray
                or row.dtype != np.float64
                or row.shape != self._shape
            ):
                row = self._coerce(row)
            if not math.isfinite(self._sum(row)):
                raise ValueError(
                    f"step() got a row with NaN or infinity: {row!r}. Skip the frame "
                    "(e.g. hold the last command) rather than feed it to the model."
                )
        for call in self._calls:
            row = call(row)
        # Stages write into buffers they reuse; the caller gets its own copy.
        if out is None:
            return row.copy()
        out[...] = row
        return out

    def reset(self) -> None:
        """Forget any state (LSTM): call at the start of every session."""
        for *_, s in self.stages:
            s.reset()

    def run(self, X, groups=None) -> np.ndarray:
        """Step every row of X in order, resetting at each session's start.

        The offline twin of the live loop: ``run(X, groups)`` equals
        ``predict(X, groups=groups)`` (to 1e-5) for the models this module
        supports.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
        groups : array-like of shape (n_samples,), default=None
            Session ids; ``None`` is one session.

        Returns
        -------
        y : ndarray of shape (n_samples, n_outputs)
        """
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2:
            raise ValueError(f"run() takes a 2-D X, got shape {X.shape!r}.")
        out = None
        for rows in session_indices(groups, len(X), owner="Stepper.run"):
            self.reset()
            for i in rows:
                if out is None:
                    first = self.step(X[i])
                    out = np.empty((len(X), len(first)))
                    out[i] = first
                else:
                    self.step(X[i], out=out[i])
        self.reset()
        return np.empty((0, self.n_outputs_ or 0)) if out is None else out

    def __repr__(self) -> str:
        parts = [
            f"  {name}: {type(est).__name__} [{kind}]"
            for name, est, kind, _ in self.stages
        ]
        slow = self.slow_stages
        if slow:
            parts.append(
                f"  slower: {', '.join(slow)} call transform/predict on a (1, n) row "
                "each step (no built-in stepper for them)"
            )
        head = f"Stepper(n_features_in_={self.n_features_in_}, n_outputs_={self.n_outputs_}"
        return head + "".join(",\n" + p for p in parts) + ")"


def _which_stepper(shape: tuple[int, ...], n_in: int) -> str:
    """What to do when a row has the wrong width: a glove frame, or joint angles."""
    from ..hand import default_hand_model

    hand = default_hand_model()
    n_quaternion = 4 * hand.n_sensors
    width = shape[-1] if shape else None
    if width == n_quaternion and n_in == hand.n_joints:
        return (
            f"that is a glove frame ({hand.n_sensors} quaternions), and the model "
            f"takes the {hand.n_joints} joint angles: step glove frames with "
            "handtool.streaming.make_glove_stepper(model, static_pose=...), which "
            "puts JointAngles with the session's static pose in front."
        )
    if width == hand.n_joints and n_in == n_quaternion:
        return (
            f"that is a row of {hand.n_joints} joint angles, and the model takes "
            f"the glove's {n_quaternion} quaternion columns (it starts with "
            "JointAngles): step it with glove frames "
            "(frame.quaternions.reshape(-1)), or use a model trained on joint angles."
        )
    return "pass the row in the columns the model was fitted on."


def make_stepper(fitted, *, check_input=True, allow_fallback=True) -> Stepper:
    """Turn a fitted estimator or Pipeline into a one-row :class:`Stepper`.

    Supported without fallback: handtool's own estimators and transformers
    (``_make_stepper``), scikit-learn's ``StandardScaler``, ``MinMaxScaler``,
    ``MaxAbsScaler``, ``RobustScaler``, ``PCA``, any selector
    (``get_support``), the plain linear regressors and single regression
    trees, composed through ``Pipeline``, ``TransformedTargetRegressor``
    (with a ``StandardScaler``, ``MinMaxScaler``, handtool's ``AngleEncoder``
    or a Pipeline of them as transformer) and ``MultiOutputRegressor``.
    A fitted search (``GridSearchCV`` and friends) is stepped as its
    ``best_estimator_``. Anything else is called with ``transform``/``predict``
    on a (1, n) row: correct but slower, and listed in the repr; except an
    estimator that wraps a sequence model (an LSTM inside an ensemble, say),
    whose per-row ``predict`` would restart the sequence at every step: that
    is a TypeError.

    Parameters
    ----------
    fitted : estimator
        A fitted regressor, transformer, Pipeline or search.
    check_input : bool, default=True
        Check each row's width and finiteness (about a microsecond).
    allow_fallback : bool, default=True
        If False, raise TypeError instead of falling back.

    Returns
    -------
    stepper : Stepper

    Raises
    ------
    TypeError
        A stage has no stepper and wraps a sequence model, or has no stepper
        and ``allow_fallback=False``.
    ValueError
        A search fitted with ``refit=False`` (no model to step).

    Examples
    --------
    >>> import numpy as np
    >>> from sklearn.linear_model import Ridge
    >>> from sklearn.pipeline import make_pipeline
    >>> from sklearn.preprocessing import StandardScaler
    >>> from handtool.streaming import make_stepper
    >>> rng = np.random.default_rng(0)
    >>> X, y = rng.normal(size=(100, 3)), rng.normal(size=(100, 2))
    >>> model = make_pipeline(StandardScaler(), Ridge()).fit(X, y)
    >>> stepper = make_stepper(model)
    >>> bool(np.allclose(stepper.step(X[0]), model.predict(X[:1])[0]))
    True
    >>> stepper
    Stepper(n_features_in_=3, n_outputs_=2,
      standardscaler: StandardScaler [built-in],
      ridge: Ridge [built-in])
    """
    stages = _forward(fitted, "", final=hasattr(fitted, "predict"))
    if not allow_fallback:
        slow = [name for name, _, kind, _ in stages if kind == FALLBACK]
        if slow:
            raise TypeError(
                f"no allocation-free stepper for stage(s) {slow!r}; pass "
                "allow_fallback=True to call their transform/predict per row."
            )
    n_in = getattr(fitted, "n_features_in_", None)
    if n_in is None and stages:
        n_in = getattr(stages[0][3], "n_in", None)
    if n_in is None:
        raise ValueError(
            f"cannot tell how many columns {type(fitted).__name__} takes; fit it on "
            "an array first."
        )
    return Stepper(stages, n_features_in=int(n_in), check_input=check_input)
