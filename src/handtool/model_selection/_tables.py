"""cv_results_ as tables: columns per candidate, and an (n_layers x n_units) grid."""

from __future__ import annotations

import numpy as np

__all__ = ["search_grid", "search_table"]


def search_table(search) -> dict[str, np.ndarray]:
    """``cv_results_`` as columns per candidate, parameters under their short names.

    ``"regressor__model__n_layers"`` becomes ``"n_layers"`` (when the short
    name is unambiguous). Negative error and time scores (``mean_test_rmse``,
    ``mean_test_predict_us``, ``mean_test_step_us``, any ``neg_*``) are also
    given positive, as ``rmse``, ``predict_us``, ``step_us``, and the fit
    time per candidate as ``fit_s``.

    Parameters
    ----------
    search : fitted GridSearchCV or RandomizedSearchCV

    Returns
    -------
    table : dict of str to ndarray
        One entry per candidate in each column.

    Examples
    --------
    >>> import numpy as np
    >>> from sklearn.linear_model import Ridge
    >>> from sklearn.model_selection import GridSearchCV
    >>> from sklearn.pipeline import make_pipeline
    >>> X = np.random.default_rng(0).normal(size=(60, 3)); y = X @ [1.0, 2.0, 0.0]
    >>> search = GridSearchCV(
    ...     make_pipeline(Ridge()), {"ridge__alpha": [0.1, 10.0]}, cv=3,
    ...     scoring={"rmse": "neg_root_mean_squared_error"}, refit="rmse",
    ... ).fit(X, y)
    >>> table = search_table(search)
    >>> table["alpha"].tolist(), bool(table["rmse"][0] < table["rmse"][1])
    ([0.1, 10.0], True)
    """
    results = search.cv_results_
    table: dict[str, np.ndarray] = {}
    params = [k[len("param_") :] for k in results if k.startswith("param_")]
    shorts = [p.rsplit("__", 1)[-1] for p in params]
    for full, short in zip(params, shorts, strict=True):
        name = short if shorts.count(short) == 1 else full
        # A parameter that only some candidates have is masked elsewhere: None.
        column = np.ma.MaskedArray(results[f"param_{full}"])
        mask = np.ma.getmaskarray(column)
        data = np.asarray(column.data.tolist(), dtype=object if mask.any() else None)
        table[name] = np.where(mask, None, data) if mask.any() else data
    table["fit_s"] = np.asarray(results["mean_fit_time"])
    table["score_s"] = np.asarray(results["mean_score_time"])
    for key, value in results.items():
        if key.startswith("mean_test_"):
            metric = key[len("mean_test_") :]
            table[key] = np.asarray(value)
            if metric in ("rmse", "predict_us", "step_us"):
                table[metric] = -np.asarray(value)
            elif metric.startswith("neg_"):
                table[metric[len("neg_") :]] = -np.asarray(value)
        elif key.startswith(("std_test_", "rank_test_")):
            table[key] = np.asarray(value)
    return table


def search_grid(search, value="mean_test_score", *, rows="n_layers", cols="n_units"):
    """One ``cv_results_`` column as a (rows x cols) grid, e.g. error over l x n.

    Parameters
    ----------
    search : fitted GridSearchCV
    value : str, default="mean_test_score"
        A column of :func:`search_table` (e.g. ``"rmse"``, ``"step_us"``,
        ``"fit_s"``, ``"mean_test_rmse"``).
    rows, cols : str, default="n_layers", "n_units"
        Short parameter names for the two axes.

    Returns
    -------
    row_values : list
    col_values : list
    grid : ndarray of shape (len(row_values), len(col_values))
        NaN where the search had no such candidate; where several candidates
        share a cell (other parameters varied), their mean.

    Examples
    --------
    >>> import numpy as np
    >>> from sklearn.model_selection import GridSearchCV
    >>> from sklearn.tree import DecisionTreeRegressor
    >>> X = np.random.default_rng(0).normal(size=(60, 2)); y = X[:, 0]
    >>> search = GridSearchCV(
    ...     DecisionTreeRegressor(random_state=0),
    ...     {"max_depth": [1, 4], "min_samples_leaf": [1, 5]}, cv=2,
    ...     scoring={"neg_mae": "neg_mean_absolute_error"}, refit="neg_mae",
    ... ).fit(X, y)
    >>> rows, cols, mae = search_grid(search, "mae", rows="max_depth", cols="min_samples_leaf")
    >>> rows, cols, mae.shape, bool(mae[1].min() < mae[0].min())
    ([1, 4], [1, 5], (2, 2), True)
    """
    table = search_table(search)
    for name in (rows, cols, value):
        if name not in table:
            raise KeyError(
                f"{name!r} is not a column of the search; have {sorted(table)!r}."
            )
    r_vals = sorted(set(table[rows].tolist()))
    c_vals = sorted(set(table[cols].tolist()))
    total = np.zeros((len(r_vals), len(c_vals)))
    count = np.zeros_like(total)
    for r, c, v in zip(table[rows], table[cols], table[value], strict=True):
        i, j = r_vals.index(r), c_vals.index(c)
        total[i, j] += float(v)
        count[i, j] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        grid = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    return r_vals, c_vals, grid
