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
    """The l x n grid of one network, cross-validated over sessions.

    One :class:`~handtool.model_selection.ArchitectureSearchCV` over
    ``layers`` x ``units``: every (candidate, fold) network trains in one
    batch, with the study's scorers
    (:func:`handtool.model_selection.study_scoring`) and the normalised MSE,
    session ids routed to the LSTM. With ``config.n_jobs`` the batch is cut
    into that many chunks trained at once (on a dask cluster under
    ``joblib.parallel_config(backend="dask")``).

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
        Advanced by one when the grid is done.

    Returns
    -------
    sweep : dict
        ``layers``, ``units``, ``folds`` (the number of folds), (layers x
        units) grids ``nmse``, ``rmse``, ``r2``, ``predict_us``, ``step_us``
        and ``fit_s`` (means over the folds), ``nmse_std`` (standard
        deviation over the folds), ``nmse_folds`` (layers x units x folds),
        and ``best``: the (l, n) of the lowest mean ``nmse``.

    Examples
    --------
    >>> from handtool.datasets import make_hand_tool_dataset
    >>> d = make_hand_tool_dataset(n_sessions=3, duration_s=8.0, random_state=0)
    >>> s = sweep_architectures(d.X, d.y, d.groups, cv=3,
    ...                         config=StudyConfig(layers=[1], units=[4, 8], max_epochs=2))
    >>> s["layers"], s["units"], np.asarray(s["nmse_folds"]).shape
    ([1], [4, 8], (1, 2, 3))
    """
    import sklearn
    from sklearn.metrics import make_scorer
    from sklearn.model_selection import GroupKFold

    from ..metrics import normalized_mse
    from ..model_selection import (
        ArchitectureSearchCV,
        SessionScorer,
        search_table,
        study_scoring,
    )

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
    if bar is not None:
        bar.set_postfix_str(f"{LABELS[model]} sweep")
    with sklearn.config_context(enable_metadata_routing=True):
        scoring = study_scoring()
        scoring["neg_nmse"] = SessionScorer(
            make_scorer(normalized_mse, greater_is_better=False)
        )
        search = ArchitectureSearchCV(
            build_model(model, config),
            {"regressor__model__n_layers": layers, "regressor__model__n_units": units},
            scoring=scoring,
            refit=False,
            cv=splitter,
            n_jobs=config.n_jobs,
            error_score="raise",
        )
        search.fit(X, y, groups=groups)
    table = search_table(search)
    table["r2"] = table["mean_test_r2"]
    n_folds = search.n_splits_
    results = search.cv_results_
    folds = np.full((len(layers), len(units), n_folds), np.nan)
    grids = {k: np.full((len(layers), len(units)), np.nan) for k in _GRIDS}
    grids["nmse_std"] = np.full((len(layers), len(units)), np.nan)
    for k, (n_layers, n_units) in enumerate(
        zip(table["n_layers"], table["n_units"], strict=True)
    ):
        i, j = layers.index(int(n_layers)), units.index(int(n_units))
        for key in _GRIDS:
            grids[key][i, j] = float(table[key][k])
        grids["nmse_std"][i, j] = float(results["std_test_neg_nmse"][k])
        for f in range(n_folds):
            folds[i, j, f] = -float(results[f"split{f}_test_neg_nmse"][k])
    if bar is not None:
        bar.update(1)
    best = np.unravel_index(int(np.nanargmin(grids["nmse"])), grids["nmse"].shape)
    return {
        "model": model,
        "layers": layers,
        "units": units,
        "folds": n_folds,
        **{k: v.tolist() for k, v in grids.items()},
        "nmse_folds": folds.tolist(),
        "best": [layers[best[0]], units[best[1]]],
    }
