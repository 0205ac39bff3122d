"""Helpers for the architecture search: session-aware and timing scorers, results tables.

scikit-learn's :class:`~sklearn.model_selection.GridSearchCV` does the search
(``n_jobs=-1`` with loky, or a dask cluster through joblib's dask backend);
this module adds what the study's "error and time versus l and n" figure
needs:

- :class:`SessionScorer` passes the test fold's session ids to ``predict``
  (with metadata routing enabled), so an :class:`~handtool.estimators.LSTMRegressor`
  restarts its state at every session instead of running on across them;
- :class:`PredictTimeScorer` and :class:`StepTimeScorer` record each
  candidate's prediction cost per sample in ``cv_results_`` (batch
  ``predict``, and the real-time stepper's one-row latency);
- :func:`study_scoring` bundles them with the wrap-aware RMSE;
- :func:`search_table` and :func:`search_grid` turn ``cv_results_`` into
  columns per candidate and an (n_layers x n_units) grid for plotting.

Examples
--------
>>> import numpy as np
>>> from sklearn.model_selection import GridSearchCV, GroupKFold
>>> from handtool.estimators import make_study_pipeline
>>> from handtool.model_selection import search_grid, study_scoring
>>> rng = np.random.default_rng(0)
>>> X = rng.normal(size=(240, 4)); y = np.c_[X[:, 0], X[:, 1] * X[:, 2]]
>>> groups = np.repeat(np.arange(4), 60)
>>> search = GridSearchCV(
...     make_study_pipeline("dfnn", max_epochs=3, random_state=0),
...     {"regressor__model__n_layers": [1, 2], "regressor__model__n_units": [4, 8]},
...     scoring=study_scoring(step_time=False), refit="rmse", cv=GroupKFold(2),
... ).fit(X, y, groups=groups)
>>> layers, units, rmse = search_grid(search, "mean_test_rmse")
>>> layers, units, rmse.shape
([1, 2], [4, 8], (2, 2))
"""

from ._scorers import (
    PredictTimeScorer,
    SessionScorer,
    StepTimeScorer,
    study_scoring,
)
from ._search import ArchitectureSearchCV
from ._tables import search_grid, search_table

__all__ = [
    "ArchitectureSearchCV",
    "PredictTimeScorer",
    "SessionScorer",
    "StepTimeScorer",
    "search_grid",
    "search_table",
    "study_scoring",
]
