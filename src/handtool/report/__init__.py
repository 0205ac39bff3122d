"""The study, reproduced: analyses, figures and a Markdown report.

:func:`reproduce` runs everything on the simulator (or on a recorded data
set) and writes the report; :func:`run_study` and :func:`write_report` are
its two halves, and :class:`StudyConfig` sets the sizes (the full study, a
:meth:`~StudyConfig.quick` one for a first look, the :meth:`~StudyConfig.demo`
size). The report holds:

- error (normalised MSE) and prediction time against hidden layers l and
  units n, for the DFNN and the LSTM;
- Table 1: per-output RMSE (deg), r2 on train and test, prediction time, for
  the DFNN, the LSTM and the baselines (tree, SVR, linear, scikit-learn MLP);
- joint importance per output (tree MDI and permutation importance on
  held-out sessions), with the top joints named;
- the networks retrained on the most important joints and on principal
  components;
- predicted against measured roll, pitch, yaw and jaw over a held-out stretch;
- the same models scored on the study's random 80/20 split (of rows; for
  the LSTM, of windows of consecutive rows) and on held-out sessions, side
  by side;
- a new surgeon: the DFNN fine-tuned on seconds of a surgeon it has not
  seen (:func:`fine_tune`), against one trained from scratch on them.

Figures are PNG (matplotlib Figures on the Agg canvas, outside pyplot, so
the caller's backend is left alone; the Okabe-Ito colour-blind-safe palette
and the cividis colour map); every number is also in ``results.json``.
"""

from ._arrays import study_arrays
from ._config import BASELINES, StudyConfig
from ._figures import FIGURES, PALETTE, sweep_figure
from ._models import fit_model, predict_model, score, step_time_us, timed_predict
from ._new_surgeon import FINE_TUNE_PARAMS, fine_tune, new_surgeon_study
from ._reproduce import reproduce, study_dataset
from ._study import StudyResults, run_study
from ._sweep import sweep_architectures
from ._write import write_report

__all__ = [
    "BASELINES",
    "FIGURES",
    "FINE_TUNE_PARAMS",
    "PALETTE",
    "StudyConfig",
    "StudyResults",
    "fine_tune",
    "fit_model",
    "new_surgeon_study",
    "predict_model",
    "reproduce",
    "run_study",
    "score",
    "step_time_us",
    "study_arrays",
    "study_dataset",
    "sweep_architectures",
    "sweep_figure",
    "timed_predict",
    "write_report",
]
