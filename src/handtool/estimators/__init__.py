"""scikit-learn regressors for the hand-to-tool map: DFNN, LSTM and baselines.

The torch networks are composition over skorch: plain
hyperparameters, a skorch net built in ``fit``. Both share ``n_layers`` and
``n_units``, so one grid ``{"n_layers": [...], "n_units": [...]}`` sweeps
either, and both implement the stepper protocol of :mod:`handtool.streaming`.

- :class:`DFNNRegressor`, :class:`LSTMRegressor`: the study's networks.
- :func:`make_study_pipeline`: scaling, the regressor and target handling
  (standardised, optionally sin/cos-encoded angles) as one estimator.
- :func:`make_baseline`: the regressors a user compares against (tree, SVR,
  linear, scikit-learn's MLP).
- :func:`save_model` / :func:`load_model` / :func:`read_model_card`: the
  model file (any fitted estimator and its model card, loaded without
  running code from the file; also ``handtool.save_model``).
- :func:`save_weights` / :func:`load_weights`: weights-only persistence
  (``torch.load(weights_only=True)``), GPU-trained models load on a CPU.
- :func:`collect_fits` / :func:`fit_pending`: record many fits (a search's
  candidates x folds x seeds, through Pipelines), then train them at once.
- :func:`export_onnx`: the DFNN, or one LSTM step, as an ONNX graph.
- What the streaming, the search, the report and the command line ask of a
  model: :func:`final_estimator`, :func:`is_sequence_model`,
  :func:`contains_sequence_model`, :func:`session_indices` (the rows of
  each session) and :func:`one_torch_thread`.
"""

from ._dfnn import DFNNRegressor
from ._engine import FitJob, collect_fits, fit_pending
from ._lstm import LSTMRegressor
from ._meta import contains_sequence_model, final_estimator, is_sequence_model
from ._model_file import (
    FORMAT_VERSION as MODEL_FORMAT_VERSION,
)
from ._model_file import (
    ModelFileError,
    PickleLoadWarning,
    UntrustedModelError,
    load_model,
    read_model_card,
    save_model,
)
from ._persist import export_onnx, load_weights, save_weights
from ._pipeline import (
    ESTIMATORS,
    SessionTargetRegressor,
    make_baseline,
    make_study_pipeline,
)
from ._sequences import session_indices
from ._torch_support import fit_progress, one_torch_thread

__all__ = [
    "ESTIMATORS",
    "MODEL_FORMAT_VERSION",
    "DFNNRegressor",
    "FitJob",
    "LSTMRegressor",
    "ModelFileError",
    "PickleLoadWarning",
    "SessionTargetRegressor",
    "UntrustedModelError",
    "collect_fits",
    "contains_sequence_model",
    "export_onnx",
    "final_estimator",
    "fit_pending",
    "fit_progress",
    "is_sequence_model",
    "load_model",
    "load_weights",
    "make_baseline",
    "make_study_pipeline",
    "one_torch_thread",
    "read_model_card",
    "save_model",
    "save_weights",
    "session_indices",
]
