"""The study's model in one line, and the baselines a user compares against."""

from __future__ import annotations

from inspect import signature
from numbers import Integral

from sklearn.base import BaseEstimator, clone
from sklearn.compose import TransformedTargetRegressor
from sklearn.decomposition import PCA
from sklearn.linear_model import LinearRegression
from sklearn.metrics import r2_score
from sklearn.multioutput import MultiOutputRegressor
from sklearn.neural_network import MLPRegressor
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVR
from sklearn.tree import DecisionTreeRegressor
from sklearn.utils.metadata_routing import MetadataRouter, MethodMapping

from ._dfnn import DFNNRegressor
from ._lstm import LSTMRegressor
from ._meta import routing_enabled

__all__ = [
    "ESTIMATORS",
    "SessionTargetRegressor",
    "make_baseline",
    "make_study_pipeline",
]

#: Names :func:`make_study_pipeline` and :func:`make_baseline` accept.
ESTIMATORS = ("dfnn", "linear", "lstm", "mlp", "svr", "tree")

_CLASSES = {
    "dfnn": DFNNRegressor,
    "lstm": LSTMRegressor,
    "tree": DecisionTreeRegressor,
    "svr": SVR,
    "linear": LinearRegression,
    "mlp": MLPRegressor,
}


def _check_params(name: str, params: dict) -> None:
    """Unknown constructor parameters as a ValueError that lists the valid ones."""
    cls = _CLASSES[name]
    valid = set(cls().get_params(deep=False))
    if name in ("dfnn", "lstm", "tree", "mlp"):
        valid.discard("random_state")  # make_baseline's own argument
    unknown = sorted(set(params) - valid)
    if unknown:
        raise ValueError(
            f"{unknown!r} {'is not a parameter' if len(unknown) == 1 else 'are not parameters'} "
            f"of {cls.__name__} (estimator {name!r}); its parameters are "
            f"{sorted(valid)!r}."
        )


class SessionTargetRegressor(TransformedTargetRegressor):
    """A TransformedTargetRegressor whose ``score`` passes session ids on to ``predict``.

    scikit-learn's :class:`~sklearn.compose.TransformedTargetRegressor`
    scores with ``predict(X)`` alone, so a search with the default scoring
    would run an LSTM over every session of a test fold as one sequence.
    Here ``score(X, y, groups=g)`` calls ``predict(X, groups=g)``, and with
    metadata routing enabled ``groups`` is routed to ``score`` wherever the
    regressor's ``predict`` requests it (``GridSearchCV(model,
    cv=GroupKFold()).fit(X, y, groups=g)`` then scores session by session).
    Fitted on a pandas ``y``, it keeps the target names as
    ``target_names_``; ``set_output(transform="pandas")`` makes the inner
    transformers pass DataFrames on and ``predict`` return a DataFrame with
    those names as columns (and X's index). Everything else is
    TransformedTargetRegressor's. :func:`make_study_pipeline` returns one.

    Examples
    --------
    >>> import numpy as np
    >>> from sklearn.linear_model import LinearRegression
    >>> from handtool.estimators import SessionTargetRegressor
    >>> X = np.arange(20.0).reshape(10, 2); y = X @ [1.0, 2.0]
    >>> model = SessionTargetRegressor(regressor=LinearRegression()).fit(X, y)
    >>> round(model.score(X, y), 6)
    1.0
    >>> import pandas as pd
    >>> Xd = pd.DataFrame(X, columns=["a", "b"]); yd = pd.DataFrame({"roll": y, "jaw": -y})
    >>> model = SessionTargetRegressor(regressor=LinearRegression()).fit(Xd, yd)
    >>> model.target_names_
    ['roll', 'jaw']
    >>> model.set_output(transform="pandas").predict(Xd.iloc[:2]).columns.tolist()
    ['roll', 'jaw']
    """

    def __init__(
        self,
        *,
        regressor=None,
        transformer=None,
        func=None,
        inverse_func=None,
        check_inverse=True,
    ):
        super().__init__(
            regressor=regressor,
            transformer=transformer,
            func=func,
            inverse_func=inverse_func,
            check_inverse=check_inverse,
        )

    def fit(self, X, y, **fit_params):
        """Fit as TransformedTargetRegressor does; keep a pandas y's column names.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
        y : array-like of shape (n_samples,) or (n_samples, n_outputs)
            A DataFrame's columns (a Series' name) become ``target_names_``.
        **fit_params : dict
            Passed on as TransformedTargetRegressor passes them.

        Returns
        -------
        self : SessionTargetRegressor
        """
        columns = getattr(y, "columns", None)
        if columns is not None:
            names = [str(c) for c in columns]
        elif getattr(y, "name", None) is not None and getattr(y, "ndim", 0) == 1:
            names = [str(y.name)]
        else:
            names = None
        super().fit(X, y, **fit_params)
        if names is not None:
            self.target_names_ = names
        elif hasattr(self, "target_names_"):
            del self.target_names_
        return self

    def set_output(self, *, transform=None):
        """Output container of the inner transformers and of :meth:`predict`.

        Parameters
        ----------
        transform : {"default", "pandas"} or None, default=None
            ``"pandas"``: the inner transformers pass DataFrames on and
            ``predict`` returns a DataFrame whose columns are
            ``target_names_`` (when fitted on a pandas ``y``) and whose index
            is X's; ``"default"``: numpy arrays; None: unchanged.

        Returns
        -------
        self : SessionTargetRegressor
        """
        if transform is None:
            return self
        if transform not in ("default", "pandas"):
            raise ValueError(
                f"transform={transform!r}: SessionTargetRegressor supports "
                "'default' and 'pandas'."
            )
        self._sklearn_output_config = {"transform": transform}
        for est in (self.regressor, getattr(self, "regressor_", None)):
            if est is not None and hasattr(est, "set_output"):
                est.set_output(transform=transform)
        return self

    def predict(self, X, **predict_params):
        """Predict as TransformedTargetRegressor does; a DataFrame with pandas output.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
        **predict_params : dict
            Passed on to the regressor's ``predict`` (e.g. ``groups``).

        Returns
        -------
        y_pred : ndarray or DataFrame of shape (n_samples,) or (n_samples, n_outputs)
        """
        pred = super().predict(X, **predict_params)
        config = getattr(self, "_sklearn_output_config", {})
        if config.get("transform") != "pandas":
            return pred
        import pandas as pd

        index = getattr(X, "index", None)
        names = getattr(self, "target_names_", None)
        if pred.ndim == 1:
            return pd.Series(pred, index=index, name=names[0] if names else None)
        return pd.DataFrame(pred, index=index, columns=names)

    def score(self, X, y, sample_weight=None, **params):
        """R² of ``predict(X, **params)`` against ``y``.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
        y : array-like of shape (n_samples,) or (n_samples, n_outputs)
        sample_weight : array-like of shape (n_samples,), default=None
        **params : dict
            Passed to :meth:`predict` (e.g. ``groups``: session ids for a
            sequence model); with metadata routing, routed as ``predict``'s.

        Returns
        -------
        score : float
        """
        return float(
            r2_score(y, self.predict(X, **params), sample_weight=sample_weight)
        )

    def get_metadata_routing(self):
        """Routing of TransformedTargetRegressor, plus ``score`` -> ``predict``.

        Returns
        -------
        routing : MetadataRouter
        """
        return MetadataRouter(owner=self).add(
            regressor=(
                LinearRegression() if self.regressor is None else self.regressor
            ),
            method_mapping=MethodMapping()
            .add(caller="fit", callee="fit")
            .add(caller="predict", callee="predict")
            .add(caller="score", callee="predict"),
        )


def make_baseline(name, *, random_state=None, **params):
    """A bare regressor by name: the study's networks or a baseline.

    Parameters
    ----------
    name : {"dfnn", "lstm", "tree", "svr", "linear", "mlp"}
        - ``"dfnn"`` / ``"lstm"``: :class:`DFNNRegressor` / :class:`LSTMRegressor`;
        - ``"tree"``: :class:`~sklearn.tree.DecisionTreeRegressor` (multi-output
          natively; the study's importance model);
        - ``"svr"``: :class:`~sklearn.svm.SVR` (RBF), one per output through
          :class:`~sklearn.multioutput.MultiOutputRegressor`;
        - ``"linear"``: :class:`~sklearn.linear_model.LinearRegression`;
        - ``"mlp"``: scikit-learn's :class:`~sklearn.neural_network.MLPRegressor`
          of the study's size (2 x 20, Adam, lr 1e-3, batch 32, 200 epochs),
          the peer of ``"dfnn"``.
    random_state : int, RandomState instance or None, default=None
        Passed to estimators that take one.
    **params
        Constructor parameters of the chosen estimator (for ``"svr"``, of the
        inner SVR). An unknown name is a ValueError that lists the valid ones.

    Returns
    -------
    estimator : regressor
        Unfitted.

    Examples
    --------
    >>> from handtool.estimators import make_baseline
    >>> make_baseline("svr", C=10.0)
    MultiOutputRegressor(estimator=SVR(C=10.0))
    >>> make_baseline("tree", max_depth=8, random_state=0)
    DecisionTreeRegressor(max_depth=8, random_state=0)
    """
    if name in _CLASSES:
        _check_params(name, params)
    if name == "dfnn":
        return DFNNRegressor(random_state=random_state, **params)
    if name == "lstm":
        return LSTMRegressor(random_state=random_state, **params)
    if name == "tree":
        return DecisionTreeRegressor(random_state=random_state, **params)
    if name == "svr":
        return MultiOutputRegressor(SVR(**params))
    if name == "linear":
        return LinearRegression(**params)
    if name == "mlp":
        defaults = {
            "hidden_layer_sizes": (20, 20),
            "learning_rate_init": 1e-3,
            "batch_size": 32,
            "max_iter": 200,
        }
        return MLPRegressor(random_state=random_state, **{**defaults, **params})
    raise ValueError(
        f"name={name!r} is not a known estimator; use one of {list(ESTIMATORS)!r} "
        "or pass an estimator instance to make_study_pipeline."
    )


def make_study_pipeline(
    estimator="dfnn",
    *,
    joint_angles=False,
    select=None,
    pca=None,
    scale=True,
    scale_targets=True,
    encode_angles=None,
    random_state=None,
    **params,
):
    """The study's model as one estimator: scaling, the regressor, target handling.

    Builds ``TransformedTargetRegressor(Pipeline([...steps, ("model", est)]),
    transformer=...)`` (as :class:`SessionTargetRegressor`, whose ``score``
    passes session ids on to ``predict``): the inputs are optionally turned into joint angles,
    standardised, reduced, and fed to the regressor, which learns
    standardised (optionally sin/cos-encoded) targets; predictions come back
    in the targets' own units (degrees). Grid keys for the regressor are
    ``"regressor__model__<param>"``, e.g. ``"regressor__model__n_layers"``.

    Parameters
    ----------
    estimator : str or regressor, default="dfnn"
        A name for :func:`make_baseline` (``"dfnn"``, ``"lstm"``, ``"tree"``,
        ``"svr"``, ``"linear"``, ``"mlp"``) or an unfitted regressor (cloned).
    joint_angles : bool or JointAngles, default=False
        Put :class:`handtool.preprocessing.JointAngles` first, so X is the
        48 raw quaternion columns (w, x, y, z per IMU, scalar first).
    select : int, selector or None, default=None
        Keep the ``select`` most important features
        (:class:`handtool.preprocessing.JointImportanceSelector`), or any
        sklearn selector given as an instance.
    pca : int or None, default=None
        Reduce to this many principal components (:class:`~sklearn.decomposition.PCA`).
    scale : bool, default=True
        Standardise the inputs (:class:`~sklearn.preprocessing.StandardScaler`).
    scale_targets : bool, default=True
        Standardise the targets for the regressor (as the study did).
    encode_angles : sequence of int or None, default=None
        Target columns to learn as (sin, cos) with
        :class:`handtool.preprocessing.AngleEncoder`, so a prediction can
        cross the +-180 deg wrap; e.g. ``[2]`` for yaw of
        (roll, pitch, yaw, jaw). Predictions are decoded to [-180, 180).
    random_state : int, RandomState instance or None, default=None
        Passed to the regressor (and the selector) when they take one.
    **params
        Constructor parameters of the regressor when ``estimator`` is a name.

    Returns
    -------
    model : SessionTargetRegressor
        A TransformedTargetRegressor, unfitted.

    Notes
    -----
    For ``"lstm"``, pass session ids at fit, predict and score. With
    metadata routing enabled (``sklearn.set_config(enable_metadata_routing=True)``)
    before this call, the LSTM requests ``groups`` for fit and predict, so
    ``model.fit(X, y, groups=g)``, ``model.predict(X, groups=g)``,
    ``model.score(X, y, groups=g)`` and ``GridSearchCV(model, ...,
    cv=GroupKFold()).fit(X, y, groups=g)`` pass them through: the search
    fits on whole training sessions and, with the default scoring as with
    :func:`handtool.model_selection.study_scoring`, predicts each test fold
    session by session. Without routing, use ``model.fit(X, y,
    model__groups=g)``, ``model.predict(X, groups=g)`` and ``model.score(X,
    y, groups=g)``; a search cannot hand a test fold's ids to ``predict``
    then, so turn routing on for it. The same holds for ``select``: with
    routing on, the selector gets the session ids too (its permutation
    importance then holds out whole sessions); without, pass
    ``select__groups=g`` to ``fit``.

    Examples
    --------
    >>> import numpy as np
    >>> from handtool.estimators import make_study_pipeline
    >>> rng = np.random.default_rng(0)
    >>> X = rng.normal(size=(300, 15))
    >>> y = np.c_[20 * X[:, 0], 5 * X[:, 1], 90 * np.tanh(X[:, 2]), 15 + 5 * np.tanh(X[:, 3])]
    >>> model = make_study_pipeline("dfnn", max_epochs=20, random_state=0)
    >>> model.fit(X, y).predict(X[:1]).shape
    (1, 4)
    >>> [name for name, _ in model.regressor.steps]
    ['scale', 'model']
    """
    if isinstance(estimator, str):
        est = make_baseline(estimator, random_state=random_state, **params)
    elif isinstance(estimator, BaseEstimator) and hasattr(estimator, "fit"):
        if params:
            raise TypeError(
                f"parameters {sorted(params)!r} are for a named estimator; set them "
                "on the estimator instance you passed instead."
            )
        est = clone(estimator)
        if random_state is not None and "random_state" in est.get_params(deep=False):
            est.set_params(random_state=random_state)
    else:
        raise TypeError(
            f"estimator={estimator!r} is neither a name in {list(ESTIMATORS)!r} "
            "nor an sklearn regressor."
        )
    if isinstance(est, LSTMRegressor) and routing_enabled():
        est.set_fit_request(groups=True).set_predict_request(groups=True)

    steps = []
    if joint_angles is not False and joint_angles is not None:
        from ..preprocessing import JointAngles

        steps.append(
            (
                "joint_angles",
                JointAngles() if joint_angles is True else clone(joint_angles),
            )
        )
    if scale:
        steps.append(("scale", StandardScaler()))
    if select is not None:
        if isinstance(select, Integral) and not isinstance(select, bool):
            from ..preprocessing import JointImportanceSelector

            selector = JointImportanceSelector(k=int(select), random_state=random_state)
        elif hasattr(select, "get_support"):
            selector = clone(select)
        else:
            raise TypeError(
                f"select={select!r} must be a number of features or an sklearn selector."
            )
        if routing_enabled() and "groups" in signature(selector.fit).parameters:
            selector.set_fit_request(groups=True)  # hold out whole sessions
        steps.append(("select", selector))
    if pca is not None:
        steps.append(("pca", PCA(n_components=pca, random_state=random_state)))
    steps.append(("model", est))

    target_steps = []
    if encode_angles is not None:
        from ..preprocessing import AngleEncoder

        target_steps.append(("encode", AngleEncoder(angle_columns=list(encode_angles))))
    if scale_targets:
        target_steps.append(("scale", StandardScaler()))
    if not target_steps:
        transformer = None
    elif len(target_steps) == 1:
        transformer = target_steps[0][1]
    else:
        transformer = Pipeline(target_steps)
    return SessionTargetRegressor(regressor=Pipeline(steps), transformer=transformer)
