"""sweep_architectures: error and prediction time over hidden layers x units."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._config import StudyConfig
from ._models import LABELS, build_model

__all__ = ["sweep_architectures"]

_GRIDS = ("nmse", "rmse", "r2", "predict_us", "step_us", "fit_s")


def sweep_architectures(
    X: NDArray[np.float64],
    y: NDArray[np.float64],
    groups: NDArray[np.int64],
    *,
    model: str = "dfnn",
    config: StudyConfig | None = None,
    cv: int | list[tuple[NDArray[np.int64], NDArray[np.int64]]] = 3,
    bar: Any = None,
) -> dict[str, Any]:
    """The l x n grid of one network, scored on held-out sessions.

    One :class:`~sklearn.model_selection.GridSearchCV` per layer count runs
    the units (so a progress bar can follow the layers), with the study's
    scorers (:func:`handtool.model_selection.study_scoring`) and the
    normalised MSE, session ids routed to the LSTM. Fits run in parallel with
    ``config.n_jobs``, on a dask cluster under
    ``joblib.parallel_config(backend="dask")``.

    Parameters
    ----------
    X, y : ndarray
        Features and targets, rows in time order within each session.
    groups : ndarray of int
        Session of every row.
    model : {"dfnn", "lstm"}, default="dfnn"
    config : StudyConfig, default=StudyConfig()
        ``layers``, ``units``, ``max_epochs``, the network parameters and
        ``n_jobs``.
    cv : int or list of (train, test) index arrays, default=3
        ``GroupKFold`` folds over the sessions, or explicit splits.
    bar : tqdm bar, optional
        Advanced by one per layer count.

    Returns
    -------
    sweep : dict
        ``layers``, ``units``, (layers x units) grids ``nmse``, ``rmse``,
        ``r2``, ``predict_us``, ``step_us`` and ``fit_s`` (means over the
        folds), and ``best``: the (l, n) of the lowest ``nmse``.

    Examples
    --------
    >>> from handtool.datasets import make_hand_tool_dataset
    >>> d = make_hand_tool_dataset(n_sessions=3, duration_s=8.0, random_state=0)
    >>> s = sweep_architectures(d.X, d.y, d.groups, cv=3,
    ...                         config=StudyConfig(layers=[1], units=[4, 8], max_epochs=2))
    >>> s["layers"], s["units"], np.asarray(s["nmse"]).shape
    ([1], [4, 8], (1, 2))
    """
    import sklearn
    from sklearn.metrics import make_scorer
    from sklearn.model_selection import GridSearchCV, GroupKFold

    from ..metrics import normalized_mse
    from ..model_selection import SessionScorer, search_table, study_scoring

    config = StudyConfig() if config is None else config
    if model not in ("dfnn", "lstm"):
        raise ValueError(
            f"model={model!r}: the sweep is over the networks, 'dfnn' or 'lstm'."
        )
    n_sessions = int(np.unique(groups).size)
    if isinstance(cv, int):
        if not 2 <= cv <= n_sessions:
            raise ValueError(
                f"cv={cv!r} folds need between 2 and the {n_sessions} sessions of the data."
            )
        splitter: Any = GroupKFold(n_splits=cv)
    else:
        splitter = cv
    layers, units = list(config.layers), list(config.units)
    grids = {k: np.full((len(layers), len(units)), np.nan) for k in _GRIDS}
    with sklearn.config_context(enable_metadata_routing=True):
        for i, n_layers in enumerate(layers):
            if bar is not None:
                bar.set_postfix_str(f"{LABELS[model]} l={n_layers}")
            scoring = study_scoring()
            scoring["neg_nmse"] = SessionScorer(
                make_scorer(normalized_mse, greater_is_better=False)
            )
            search = GridSearchCV(
                build_model(model, config, layers=n_layers),
                {"regressor__model__n_units": units},
                scoring=scoring,
                refit=False,
                cv=splitter,
                n_jobs=config.n_jobs,
                error_score="raise",
            )
            search.fit(X, y, groups=groups)
            table = search_table(search)
            table["r2"] = table["mean_test_r2"]
            for j, n_units in enumerate(units):
                k = int(np.flatnonzero(table["n_units"] == n_units)[0])
                for key in _GRIDS:
                    grids[key][i, j] = float(table[key][k])
            if bar is not None:
                bar.update(1)
    best = np.unravel_index(int(np.nanargmin(grids["nmse"])), grids["nmse"].shape)
    return {
        "model": model,
        "layers": layers,
        "units": units,
        **{k: v.tolist() for k, v in grids.items()},
        "best": [layers[best[0]], units[best[1]]],
    }
