"""JSON encoding of stream samples and Foxglove messages."""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

import numpy as np

_dumps = json.JSONEncoder(
    ensure_ascii=True, allow_nan=False, separators=(",", ":"), check_circular=False
).encode


def jsonable(value: Any) -> Any:
    """A JSON-ready copy of a field value: arrays to lists, NaN/inf to None.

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


def encode_sample(host_ns: int, counter: int, fields: Mapping[str, Any]) -> bytes:
    """One stream sample as the JSON bytes of its message.

    Examples
    --------
    >>> encode_sample(10, 3, {"counts": np.int32(-5)})
    b'{"counter":3,"host_ns":10,"counts":-5}'
    """
    msg = {"counter": int(counter), "host_ns": int(host_ns)}
    for key, value in fields.items():
        msg[key] = jsonable(value)
    return _dumps(msg).encode()


def encode(obj: Any) -> bytes:
    """Compact JSON bytes of plain data (raises on NaN)."""
    return _dumps(obj).encode()


def foxglove_time(host_ns: int) -> dict[str, int]:
    """Foxglove's ``{"sec", "nsec"}`` time from nanoseconds."""
    sec, nsec = divmod(int(host_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}
