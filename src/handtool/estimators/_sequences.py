"""Sessions and training windows for the sequence model (private)."""

from __future__ import annotations

import numpy as np

__all__ = ["session_indices", "training_windows"]


def session_indices(groups, n_samples: int, *, owner: str) -> list[np.ndarray]:
    """Row indices of each session, sessions in order of first appearance.

    Within a session the rows keep their order in X (time order). ``None``
    means one session of every row.
    """
    if groups is None:
        return [np.arange(n_samples)]
    groups = np.asarray(groups)
    if groups.ndim != 1 or groups.shape[0] != n_samples:
        raise ValueError(
            f"{owner}: groups has shape {groups.shape!r} but X has {n_samples} "
            "rows; pass one session id per row of X."
        )
    if groups.dtype.kind == "f" and np.isnan(groups).any():
        raise ValueError(f"{owner}: groups contains NaN; every row needs a session id.")
    if n_samples == 0:
        return []
    _, first, inverse = np.unique(groups, return_index=True, return_inverse=True)
    rows = np.argsort(inverse, kind="stable")
    bounds = np.cumsum(np.bincount(inverse))[:-1]
    per_group = np.split(rows, bounds)
    return [per_group[k] for k in np.argsort(first, kind="stable")]


def _session_windows(n: int, length: int, burn_in: int) -> list[tuple[int, int]]:
    """(start, first scored row) of each window of one session of ``n`` rows.

    The first window starts at the session's start, with the state at zero
    as in prediction, and every row is scored. Later windows start
    ``burn_in`` rows before the first row they score, so the state is warmed
    up on real data before the loss counts; the last window is moved back to
    end on the session's last row. Every row is scored exactly once.
    """
    windows = [(0, 0)]
    covered = length
    while covered < n:
        start = covered - burn_in
        if start + length > n:
            start = n - length
        windows.append((start, covered - start))
        covered = start + length
    return windows


def training_windows(
    X: np.ndarray,
    y: np.ndarray,
    sessions: list[np.ndarray],
    length: int,
    burn_in: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Stack the windows: X (n_windows, length, n_features), y with NaN on unscored rows.

    A session shorter than ``length`` is one shorter window, from its first
    row with the state at zero as in prediction, every row scored; it is
    padded at its end (with its last row, targets NaN) to the common length,
    which the causal model never looks back from. The common length is
    ``length``, or the longest session when every session is shorter.
    """
    length = min(length, max((len(rows) for rows in sessions), default=length))
    index, first_scored, n_real = [], [], []
    for rows in sessions:
        if len(rows) < length:
            padded = np.full(length, rows[-1])
            padded[: len(rows)] = rows
            index.append(padded)
            first_scored.append(0)
            n_real.append(len(rows))
            continue
        for start, scored in _session_windows(len(rows), length, burn_in):
            index.append(rows[start : start + length])
            first_scored.append(scored)
            n_real.append(length)
    index = np.asarray(index)
    Xw = X[index]
    yw = y[index]
    at = np.arange(length)[None, :]
    unscored = (at < np.asarray(first_scored)[:, None]) | (
        at >= np.asarray(n_real)[:, None]
    )
    yw[unscored] = np.nan
    return Xw, yw
