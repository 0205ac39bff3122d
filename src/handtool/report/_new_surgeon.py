"""A new surgeon: fine-tune a trained model on seconds of their data, or train afresh."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..dataset import Dataset
from ..estimators import final_estimator, is_sequence_model
from ._arrays import study_arrays
from ._config import StudyConfig
from ._models import build_model, fit_model, predict_model, score

__all__ = ["FINE_TUNE_PARAMS", "fine_tune", "new_surgeon_data", "new_surgeon_study"]

#: How a network is fine-tuned, and trained afresh on the same few seconds:
#: a fifth of the rows held out, stop when their loss stops improving.
FINE_TUNE_PARAMS: dict[str, Any] = {
    "validation": 0.2,
    "early_stopping": True,
    "patience": 20,
}


def fine_tune(
    model: Any,
    X: NDArray[np.float64],
    y: NDArray[np.float64],
    groups: NDArray[np.int64] | None = None,
    **params: Any,
) -> Any:
    """A copy of a fitted study pipeline, its network trained on from its weights.

    The pipeline's input scaler and target transformer stay as fitted on
    the original training data (the network's inputs and outputs keep their
    meaning); only the network trains on, with ``warm_start=True``, on
    ``X, y`` passed through them. ``params`` set the network's training
    parameters for this fit (``max_epochs``, ``lr``, ``validation``...).

    Parameters
    ----------
    model : fitted SessionTargetRegressor
        A pipeline of :func:`handtool.estimators.make_study_pipeline`, DFNN
        or LSTM (e.g. loaded with :func:`handtool.load_model`).
    X, y : ndarray
        The new data (e.g. a short recording of a new surgeon).
    groups : ndarray of int, optional
        Session of every row, for an LSTM.
    **params
        Network parameters for the fine-tuning fit.

    Returns
    -------
    model : SessionTargetRegressor
        The fine-tuned copy; ``model`` itself is left as it was.

    Examples
    --------
    >>> from handtool.datasets import make_hand_tool_dataset
    >>> from handtool.estimators import make_study_pipeline
    >>> d = make_hand_tool_dataset(n_sessions=2, duration_s=6.0, random_state=0)
    >>> base = make_study_pipeline("dfnn", max_epochs=2, random_state=0).fit(d.X, d.y)
    >>> tuned = fine_tune(base, d.X[:60], d.y[:60], max_epochs=3)
    >>> net = tuned.regressor_.named_steps["model"]
    >>> net.n_epochs_, base.regressor_.named_steps["model"].n_epochs_
    (5, 2)
    """
    tuned = copy.deepcopy(model)
    regressor = getattr(tuned, "regressor_", None)
    transformer = getattr(tuned, "transformer_", None)
    if regressor is None or transformer is None or not hasattr(regressor, "steps"):
        raise ValueError(
            f"fine_tune needs a fitted study pipeline (make_study_pipeline: a target "
            f"transformer around a Pipeline ending in a network), got "
            f"{type(model).__name__}; train one first ('handtool train')."
        )
    net = final_estimator(tuned)
    if "warm_start" not in net.get_params():
        raise ValueError(
            f"fine_tune continues a network's training; {type(net).__name__} "
            "cannot (use a DFNN or an LSTM)."
        )
    y2 = np.asarray(y, dtype=np.float64)
    yt = transformer.transform(y2.reshape(len(y2), -1))
    Xt = regressor[:-1].transform(X) if len(regressor.steps) > 1 else X
    net.set_params(**params, warm_start=True)
    if is_sequence_model(net):
        net.fit(Xt, yt, groups=groups)
    else:
        net.fit(Xt, yt)
    net.set_params(warm_start=False)
    return tuned


def new_surgeon_data(
    dataset: Dataset, seconds: float, test_s: float, random_state: int
) -> tuple[Dataset, Dataset]:
    """A surgeon the simulator has not used: a recording of ``seconds``, a test session.

    The surgeon is drawn with a seed apart from the study data's, so they
    differ from the data's surgeons in hand size, posture, synergies, tempo
    and grip (:class:`handtool.datasets.Surgeon`); rate and representation
    are the data set's.
    """
    from ..datasets import Surgeon, make_hand_tool_dataset

    rng = np.random.default_rng([int(random_state), 1013])
    surgeon = Surgeon.random(rng, name="new-surgeon")
    rate = float(dataset.meta.get("rate") or 30.0)
    kw = {
        "surgeons": [surgeon],
        "rate": rate,
        "representation": dataset.meta.get("representation", "angles"),
    }
    recording = make_hand_tool_dataset(
        n_sessions=1,
        duration_s=max(float(seconds), 1.0),
        random_state=np.random.default_rng([int(random_state), 1014]),
        **kw,
    )
    test = make_hand_tool_dataset(
        n_sessions=1,
        duration_s=float(test_s),
        random_state=np.random.default_rng([int(random_state), 1015]),
        **kw,
    )
    return recording, test


def _mean_rmse(y_true: NDArray[np.float64], y_pred: NDArray[np.float64]) -> float:
    return float(np.mean(score(y_true, y_pred)["rmse"]))


def new_surgeon_study(
    model: Any,
    dataset: Dataset,
    reference_rmse: float,
    *,
    layers: int,
    units: int,
    config: StudyConfig,
) -> dict[str, Any]:
    """Error on a new surgeon against seconds of their data: fine-tuned and afresh.

    For every ``s`` in ``config.new_surgeon_seconds``: the study's DFNN
    (``model``, trained on the study's training sessions) fine-tuned on the
    first ``s`` seconds of a new surgeon's recording (:func:`fine_tune`),
    and a DFNN of the same architecture trained from scratch on the same
    rows, both with :data:`FINE_TUNE_PARAMS` and ``config.max_epochs``;
    each scored on another session of the new surgeon. All the networks
    train in one batch. ``reference_rmse`` is the held-out-session error of
    surgeons seen in training (Table 1's), the goal 1.2 times it.

    Returns
    -------
    result : dict
        ``seconds``, ``fine_tuned`` and ``scratch`` (mean RMSE over the
        outputs, degrees; ``scratch`` is None at 0 s), ``reference``,
        ``goal_ratio`` (1.2), ``rows`` per ``s``, ``surgeon``, ``test_rows``.
    """
    from ..estimators import collect_fits, fit_pending

    seconds = [float(s) for s in config.new_surgeon_seconds]
    recording, test = new_surgeon_data(
        dataset, max(seconds), config.new_surgeon_test_s, config.random_state
    )
    Xr, _ = study_arrays(recording)
    Xt, _ = study_arrays(test)
    rate = float(recording.meta["rate"])
    params = {**FINE_TUNE_PARAMS, "max_epochs": config.max_epochs}
    tuned: dict[float, Any] = {}
    scratch: dict[float, Any] = {}
    rows: dict[float, int] = {}
    with collect_fits() as jobs:
        for s in seconds:
            n = round(s * rate)
            rows[s] = n
            if n == 0:
                tuned[s] = model
                continue
            # Too few rows to hold a fifth out: train on every row, no stopping.
            extra = params if n >= 50 else {"max_epochs": config.max_epochs}
            tuned[s] = fine_tune(model, Xr[:n], recording.y[:n], **extra)
            fresh = build_model("dfnn", config, layers=layers, units=units)
            fresh.set_params(**{f"regressor__model__{k}": v for k, v in extra.items()})
            fit_model(fresh, Xr[:n], recording.y[:n], None)
            scratch[s] = fresh
    fit_pending(jobs, n_jobs=config.n_jobs)
    return {
        "seconds": seconds,
        "rows": [rows[s] for s in seconds],
        "fine_tuned": [
            _mean_rmse(test.y, predict_model(tuned[s], Xt, None)) for s in seconds
        ],
        "scratch": [
            _mean_rmse(test.y, predict_model(scratch[s], Xt, None))
            if s in scratch
            else None
            for s in seconds
        ],
        "reference": float(reference_rmse),
        "goal_ratio": 1.2,
        "surgeon": "new-surgeon",
        "test_rows": len(Xt),
        "model": f"DFNN l={layers} n={units}",
    }
