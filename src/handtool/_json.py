"""numpy values as JSON: the one encoder of the package (private, base layer)."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["json_default", "jsonable"]


def json_default(value: Any) -> Any:
    """``json.dumps(..., default=json_default)``: numpy arrays and scalars as plain data.

    Anything else is a TypeError, as ``json`` raises it, for the caller to
    report or to extend (see the recording's writer).

    Examples
    --------
    >>> import json
    >>> json.dumps({"a": np.arange(2), "b": np.float32(0.5)}, default=json_default)
    '{"a": [0, 1], "b": 0.5}'
    """
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON-serialisable")


def jsonable(value: Any) -> Any:
    """A JSON-ready copy of a value: arrays to lists, NaN/inf to None.

    For JSON that must be strict (no NaN token), as the recording's
    messages are.

    Examples
    --------
    >>> jsonable(np.array([1.0, np.nan]))
    [1.0, None]
    >>> jsonable(np.int64(3)), jsonable(np.array([[True, False]]))
    (3, [[True, False]])
    """
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "f":
            finite = np.isfinite(value)
            if not finite.all():
                obj = value.astype(object)
                obj[~finite] = None
                return obj.tolist()
        return value.tolist()
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return None
    if isinstance(value, list | tuple):
        return jsonable(np.asarray(value))
    return value
