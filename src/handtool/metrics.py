"""Wrap-aware regression metrics for angles, and the study's Table 1.

Every residual is wrapped to [-180, 180) degrees before it is squared, so a
prediction of 179 deg against a truth of -179 deg is a 2 deg error, not 358.
Wrapping is harmless for outputs that never come near the wrap (such as the
jaw angle, 0-30 deg): their residuals are far below 180 deg.

The functions take ``y`` of shape (n_samples,) or (n_samples, n_outputs), in
degrees, and return one value per output unless told otherwise.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from .exceptions import DataWarning
from .rotations import angle_difference, geodesic_angle

__all__ = [
    "check_data",
    "constant_outputs",
    "geodesic_error",
    "normalized_mse",
    "r2_per_output",
    "regression_report",
    "rmse_per_output",
]

TARGET_NAMES = ("roll", "pitch", "yaw", "jaw")


def _check_pair(y_true: ArrayLike, y_pred: ArrayLike) -> tuple[NDArray, NDArray]:
    a = np.asarray(y_true, dtype=np.float64)
    b = np.asarray(y_pred, dtype=np.float64)
    if a.ndim == 1:
        a = a[:, None]
    if b.ndim == 1:
        b = b[:, None]
    if a.ndim != 2 or a.shape != b.shape:
        raise ValueError(
            f"y_true and y_pred must have the same shape (n_samples, n_outputs), "
            f"got {np.shape(y_true)!r} and {np.shape(y_pred)!r}."
        )
    if a.shape[0] == 0:
        raise ValueError("y_true is empty; metrics need at least one sample.")
    for name, arr in (("y_true", a), ("y_pred", b)):
        if not np.isfinite(arr).all():
            raise ValueError(
                f"{name} contains NaN or infinity; drop invalid rows before scoring."
            )
    return a, b


def _residuals(a: NDArray, b: NDArray, wrap: bool) -> NDArray:
    return angle_difference(b, a) if wrap else b - a


def _circular_deviation(a: NDArray, wrap: bool) -> NDArray:
    """Deviation of each value from its column's (circular) mean."""
    if not wrap:
        return a - a.mean(axis=0)
    rad = np.radians(a)
    mean = np.degrees(np.arctan2(np.sin(rad).mean(axis=0), np.cos(rad).mean(axis=0)))
    return angle_difference(a, mean)


def _finish(values: NDArray, multioutput: str) -> NDArray | float:
    if multioutput == "raw_values":
        return values
    if multioutput == "uniform_average":
        return float(values.mean())
    raise ValueError(
        f"multioutput={multioutput!r} is not supported; use 'raw_values' or "
        "'uniform_average'."
    )


def rmse_per_output(
    y_true: ArrayLike,
    y_pred: ArrayLike,
    *,
    wrap: bool = True,
    multioutput: str = "raw_values",
) -> NDArray[np.float64] | float:
    """Root-mean-square error of each output, in degrees, wrap-aware.

    Parameters
    ----------
    y_true, y_pred : array-like of shape (n_samples,) or (n_samples, n_outputs)
        Degrees.
    wrap : bool, default=True
        Wrap residuals to [-180, 180) before squaring.
    multioutput : {"raw_values", "uniform_average"}, default="raw_values"

    Returns
    -------
    rmse : ndarray of shape (n_outputs,) or float

    Examples
    --------
    >>> rmse_per_output([[179.0, 10.0]], [[-179.0, 13.0]])
    array([2., 3.])
    """
    a, b = _check_pair(y_true, y_pred)
    r = _residuals(a, b, wrap)
    return _finish(np.sqrt(np.mean(r**2, axis=0)), multioutput)


def r2_per_output(
    y_true: ArrayLike,
    y_pred: ArrayLike,
    *,
    wrap: bool = True,
    multioutput: str = "raw_values",
) -> NDArray[np.float64] | float:
    """Coefficient of determination of each output, wrap-aware.

    ``1 - SS_res / SS_tot`` with wrapped residuals, and ``SS_tot`` taken
    around the circular mean of ``y_true``. Away from the wrap this equals
    :func:`sklearn.metrics.r2_score`.

    Parameters
    ----------
    y_true, y_pred : array-like of shape (n_samples,) or (n_samples, n_outputs)
        Degrees.
    wrap : bool, default=True
        Treat the outputs as angles in degrees.
    multioutput : {"raw_values", "uniform_average"}, default="raw_values"

    Returns
    -------
    r2 : ndarray of shape (n_outputs,) or float
        NaN for a ``y_true`` column that is constant (to rounding): r2 is
        undefined there, as nothing varies to be explained
        (:func:`constant_outputs` finds them). scikit-learn's ``r2_score``
        reports 1.0 or 0.0 instead, and a column constant but for rounding
        gives it values such as -1.8e28.

    Examples
    --------
    >>> y = np.array([[170.0], [-170.0], [175.0], [-175.0]])
    >>> r2_per_output(y, y + 1.0).round(3)
    array([0.984])
    >>> r2_per_output([[30.0, 1.0], [30.0, 2.0]], [[29.0, 1.0], [30.0, 2.0]])
    array([nan,  1.])
    """
    a, b = _check_pair(y_true, y_pred)
    ss_res = np.sum(_residuals(a, b, wrap) ** 2, axis=0)
    ss_tot = np.sum(_circular_deviation(a, wrap) ** 2, axis=0)
    constant = _constant(a, ss_tot)
    with np.errstate(divide="ignore", invalid="ignore"):
        r2 = np.where(constant, np.nan, 1.0 - ss_res / np.where(constant, 1.0, ss_tot))
    return _finish(r2, multioutput)


def _constant(a: NDArray, ss_tot: NDArray) -> NDArray[np.bool_]:
    """Columns whose spread is within float rounding of their magnitude."""
    scale = np.maximum(np.abs(a).max(axis=0), 1.0)
    return ss_tot <= len(a) * (1e-9 * scale) ** 2


def constant_outputs(y_true: ArrayLike, *, wrap: bool = True) -> NDArray[np.bool_]:
    """Which columns of ``y_true`` are constant, so r2 is undefined on them.

    Parameters
    ----------
    y_true : array-like of shape (n_samples,) or (n_samples, n_outputs)
    wrap : bool, default=True
        Treat the outputs as angles in degrees.

    Returns
    -------
    constant : ndarray of bool, shape (n_outputs,)

    Examples
    --------
    >>> constant_outputs([[30.0, 1.0], [30.0, 2.0]]).tolist()
    [True, False]
    """
    a = np.asarray(y_true, dtype=np.float64)
    a = a[:, None] if a.ndim == 1 else a
    if a.ndim != 2 or not len(a) or not np.isfinite(a).all():
        raise ValueError(
            f"y_true must be a finite array of shape (n_samples, n_outputs), got {a.shape!r}."
        )
    return _constant(a, np.sum(_circular_deviation(a, wrap) ** 2, axis=0))


def normalized_mse(
    y_true: ArrayLike,
    y_pred: ArrayLike,
    *,
    wrap: bool = True,
    multioutput: str = "uniform_average",
) -> NDArray[np.float64] | float:
    """Mean squared error of the standardised outputs, as the study reported.

    The study trained on standardised targets and reported the loss there:
    the MSE of ``(y - mean) / std`` per output, which equals the output's MSE
    divided by its variance. Residuals are wrapped; the variance is taken
    around the circular mean.

    Parameters
    ----------
    y_true, y_pred : array-like of shape (n_samples,) or (n_samples, n_outputs)
        Degrees.
    wrap : bool, default=True
    multioutput : {"raw_values", "uniform_average"}, default="uniform_average"

    Returns
    -------
    nmse : float or ndarray of shape (n_outputs,)
        0 is perfect; predicting the mean scores about 1.

    Examples
    --------
    >>> y = np.array([[0.0], [10.0], [20.0], [30.0]])
    >>> float(normalized_mse(y, np.full_like(y, 15.0)))
    1.0
    """
    a, b = _check_pair(y_true, y_pred)
    mse = np.mean(_residuals(a, b, wrap) ** 2, axis=0)
    var = np.mean(_circular_deviation(a, wrap) ** 2, axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        nmse = np.where(
            var > 0, mse / np.where(var > 0, var, 1.0), np.where(mse > 0, np.inf, 0.0)
        )
    return _finish(nmse, multioutput)


def geodesic_error(
    rpy_true: ArrayLike, rpy_pred: ArrayLike, *, seq: str = "xyz"
) -> NDArray[np.float64]:
    """Angle of the rotation between true and predicted orientation, per sample.

    Unlike per-axis errors this does not depend on the Euler convention and
    has no wrap or gimbal-lock artefacts.

    Parameters
    ----------
    rpy_true, rpy_pred : array-like of shape (n_samples, 3)
        Roll, pitch, yaw in degrees (extra columns such as the jaw are
        ignored).
    seq : str, default="xyz"
        The Euler sequence the angles follow (scipy notation).

    Returns
    -------
    error : ndarray of shape (n_samples,)
        Degrees, in [0, 180].

    Examples
    --------
    >>> geodesic_error([[0.0, 0.0, 179.0]], [[0.0, 0.0, -179.0]]).round(6)
    array([2.])
    """
    a = np.asarray(rpy_true, dtype=np.float64)
    b = np.asarray(rpy_pred, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] < 3 or a.shape != b.shape:
        raise ValueError(
            "rpy_true and rpy_pred must both have shape (n_samples, 3) or more "
            f"columns, got {a.shape!r} and {b.shape!r}."
        )
    ra = Rotation.from_euler(seq, a[:, :3], degrees=True)
    rb = Rotation.from_euler(seq, b[:, :3], degrees=True)
    return np.asarray(geodesic_angle(ra, rb))


def regression_report(
    y_true: ArrayLike,
    y_pred: ArrayLike | Mapping[str, ArrayLike],
    *,
    target_names: Sequence[str] | None = None,
    y_train: ArrayLike | None = None,
    y_train_pred: ArrayLike | Mapping[str, ArrayLike] | None = None,
    predict_time: float | Mapping[str, float] | None = None,
    wrap: bool = True,
    digits: int = 2,
    output_dict: bool = False,
) -> str | dict[str, dict[str, dict[str, float]]]:
    """A table like the study's Table 1: RMSE and r2 per output, per model.

    Parameters
    ----------
    y_true : array-like of shape (n_samples, n_outputs)
        Held-out targets, degrees.
    y_pred : array-like or mapping of str to array-like
        Predictions on the held-out rows; a mapping compares several models
        (model name -> predictions).
    target_names : sequence of str, default=None
        Output names; ``roll pitch yaw jaw`` for four outputs, else
        ``y0, y1...``.
    y_train, y_train_pred : array-like or mapping, default=None
        Training targets and predictions, for the train r2 column.
    predict_time : float or mapping of str to float, default=None
        Prediction time per sample in seconds, shown in milliseconds.
    wrap : bool, default=True
        Wrap residuals (see :func:`rmse_per_output`).
    digits : int, default=2
    output_dict : bool, default=False
        Return ``{model: {output: {"rmse", "r2_test", "r2_train"}}}`` instead
        of text (``"predict_time_ms"`` sits under the key ``"_model"``).

    Returns
    -------
    report : str or dict

    Examples
    --------
    >>> y = np.array([[0.0, 5.0], [10.0, 15.0], [20.0, 25.0]])
    >>> print(regression_report(y, y + 1.0, target_names=["roll", "jaw"]))
    model  output  RMSE (deg)  r2 train  r2 test  time (ms)
    -----  ------  ----------  --------  -------  ---------
    model  roll          1.00         -     0.98          -
           jaw           1.00         -     0.98
    """
    preds = dict(y_pred) if isinstance(y_pred, Mapping) else {"model": y_pred}
    if y_train_pred is None:
        train_preds: dict[str, ArrayLike] = {}
    elif isinstance(y_train_pred, Mapping):
        train_preds = dict(y_train_pred)
    else:
        train_preds = {next(iter(preds)): y_train_pred}
    if train_preds and y_train is None:
        raise ValueError(
            "y_train_pred was given without y_train; pass both or neither."
        )
    if isinstance(predict_time, Mapping):
        times = dict(predict_time)
    elif predict_time is None:
        times = {}
    else:
        times = {next(iter(preds)): float(predict_time)}
    n_out = _check_pair(y_true, next(iter(preds.values())))[0].shape[1]
    if target_names is None:
        target_names = TARGET_NAMES if n_out == 4 else [f"y{i}" for i in range(n_out)]
    names = list(target_names)
    if len(names) != n_out:
        raise ValueError(
            f"target_names has {len(names)} names for {n_out} outputs: {names!r}."
        )

    result: dict[str, dict[str, dict[str, float]]] = {}
    for model, pred in preds.items():
        rmse = rmse_per_output(y_true, pred, wrap=wrap)
        r2 = r2_per_output(y_true, pred, wrap=wrap)
        if model in train_preds:
            r2_train = r2_per_output(y_train, train_preds[model], wrap=wrap)  # type: ignore[arg-type]
        else:
            r2_train = np.full(n_out, np.nan)
        entry = {
            name: {
                "rmse": float(rmse[i]),
                "r2_test": float(r2[i]),
                "r2_train": float(r2_train[i]),
            }
            for i, name in enumerate(names)
        }
        entry["_model"] = {
            "predict_time_ms": times[model] * 1e3 if model in times else np.nan
        }
        result[model] = entry
    if output_dict:
        return result

    def fmt(v: float) -> str:
        return "-" if not np.isfinite(v) else f"{v:.{digits}f}"

    header = ["model", "output", "RMSE (deg)", "r2 train", "r2 test", "time (ms)"]
    rows = []
    for model, entry in result.items():
        t = entry["_model"]["predict_time_ms"]
        for i, name in enumerate(names):
            rows.append(
                [
                    model if i == 0 else "",
                    name,
                    fmt(entry[name]["rmse"]),
                    fmt(entry[name]["r2_train"]),
                    fmt(entry[name]["r2_test"]),
                    fmt(t) if i == 0 else "",
                ]
            )
    widths = [max(len(h), *(len(r[k]) for r in rows)) for k, h in enumerate(header)]
    left = {0, 1}

    def line(cells: list[str]) -> str:
        out = [
            c.ljust(w) if k in left else c.rjust(w)
            for k, (c, w) in enumerate(zip(cells, widths, strict=True))
        ]
        return "  ".join(out).rstrip()

    text = [line(header), line(["-" * w for w in widths])]
    text += [line(r) for r in rows]
    text += _constant_notes(y_true, names, wrap, "test")
    if y_train is not None and train_preds:
        text += _constant_notes(y_train, names, wrap, "training")
    return "\n".join(text)


def _constant_notes(
    y: ArrayLike, names: list[str], wrap: bool, which: str
) -> list[str]:
    """A line per output that is constant in ``y``: why its r2 shows '-'."""
    a = np.asarray(y, dtype=np.float64)
    a = a[:, None] if a.ndim == 1 else a
    return [
        f"note: r2 {which} of {name} is undefined (-): {name} is {a[0, i]:.2f} on every "
        f"{which} row, so there is no variation to explain (a constant target: check "
        "its calibration)"
        for i, name in enumerate(names)
        if constant_outputs(a, wrap=wrap)[i]
    ]


def check_data(
    X: ArrayLike | None,
    y: ArrayLike,
    *,
    groups: ArrayLike | None = None,
    target_names: Sequence[str] | None = None,
    session_names: Sequence[str] | None = None,
    what: str = "data",
) -> list[str]:
    """Warn about data that cannot be right; returns the warnings' messages.

    Checks: fewer than two rows; inputs that are all constant; a target
    that is constant over a whole session (its r2 would be undefined, and
    a jaw constant over a session means its calibration maps every count to
    one end). Each finding is a :class:`~handtool.exceptions.DataWarning`.

    Parameters
    ----------
    X : array-like of shape (n_samples, n_features) or None
    y : array-like of shape (n_samples, n_outputs)
    groups : array-like of shape (n_samples,), optional
        Session ids; default one session.
    target_names, session_names : sequence of str, optional
        For the messages.
    what : str, default="data"
        What the rows are, for the messages ("training data"...).

    Returns
    -------
    messages : list of str

    Examples
    --------
    >>> import warnings
    >>> with warnings.catch_warnings(record=True):
    ...     warnings.simplefilter("always")
    ...     check_data([[0.0], [1.0]], [[30.0], [30.0]], target_names=["jaw"])
    ['jaw is 30.00 on every row of session 0 of the data: check its source (for a jaw, the jaw calibration)']
    """
    yy = np.asarray(y, dtype=np.float64)
    yy = yy[:, None] if yy.ndim == 1 else yy
    names = list(target_names or [f"y{i}" for i in range(yy.shape[1])])
    out: list[str] = []
    if len(yy) < 2:
        out.append(
            f"the {what} have {len(yy)} row(s): nothing can be learned or scored from so few"
        )
    if X is not None and len(yy) >= 2:
        xx = np.asarray(X, dtype=np.float64)
        xx = xx.reshape(len(xx), -1)
        if np.all(np.nanmax(xx, axis=0) - np.nanmin(xx, axis=0) == 0):
            out.append(
                f"every input of the {what} is constant over its {len(xx)} rows: the "
                "glove did not move (or was not read)"
            )
    g = np.zeros(len(yy), np.int64) if groups is None else np.asarray(groups)
    for k in np.unique(g):
        rows = yy[g == k]
        if len(rows) < 2 or not np.isfinite(rows).all():
            continue
        label = session_names[int(k)] if session_names is not None else str(k)
        for i in np.flatnonzero(constant_outputs(rows)):
            out.append(
                f"{names[i]} is {rows[0, i]:.2f} on every row of session {label} of the "
                f"{what}: check its source (for a jaw, the jaw calibration)"
            )
    for message in out:
        warnings.warn(message, DataWarning, stacklevel=2)
    return out
