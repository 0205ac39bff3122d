"""JSON encoding of stream samples and Foxglove messages."""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

from .._json import jsonable

_dumps = json.JSONEncoder(
    ensure_ascii=True, allow_nan=False, separators=(",", ":"), check_circular=False
).encode


def encode_sample(host_ns: int, counter: int, fields: Mapping[str, Any]) -> bytes:
    """One stream sample as the JSON bytes of its message.

    Examples
    --------
    >>> import numpy as np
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
