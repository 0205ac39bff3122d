"""scikit-learn regressors for the hand-to-tool map: DFNN, LSTM and baselines.

The torch networks are composition over skorch (DESIGN.md): plain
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
- :func:`export_onnx`: the DFNN, or one LSTM step, as an ONNX graph.
"""

from ._dfnn import DFNNRegressor
from ._lstm import LSTMRegressor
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
from ._pipeline import make_baseline, make_study_pipeline
from ._torch import fit_progress

__all__ = [
    "MODEL_FORMAT_VERSION",
    "DFNNRegressor",
    "LSTMRegressor",
    "ModelFileError",
    "PickleLoadWarning",
    "UntrustedModelError",
    "export_onnx",
    "fit_progress",
    "load_model",
    "load_weights",
    "make_baseline",
    "make_study_pipeline",
    "read_model_card",
    "save_model",
    "save_weights",
]
