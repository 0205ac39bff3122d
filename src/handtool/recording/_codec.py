"""JSON encoding of the JSON channels (logs, status) and of JSON-valued fields."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from .._json import json_default

_dumps = json.JSONEncoder(
    ensure_ascii=True, allow_nan=False, separators=(",", ":"), check_circular=False
).encode


def encode(obj: Any) -> bytes:
    """Compact JSON bytes of plain data (raises on NaN)."""
    return _dumps(obj).encode()


def foxglove_time(host_ns: int) -> dict[str, int]:
    """Foxglove's ``{"sec", "nsec"}`` time from nanoseconds."""
    sec, nsec = divmod(int(host_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _json_default(obj: Any) -> Any:
    """:func:`~handtool._json.json_default`, and bytes, paths, ``to_dict()``, else repr."""
    try:
        return json_default(obj)
    except TypeError:
        pass
    if isinstance(obj, bytes):
        return obj.decode("latin-1")
    if isinstance(obj, Path):
        return str(obj)
    to_dict = getattr(obj, "to_dict", None)
    if callable(to_dict):
        return to_dict()
    return repr(obj)


def to_json_text(obj: Any) -> str:
    """JSON text of plain data, numpy arrays, and objects with ``to_dict()``."""
    to_json = getattr(obj, "to_json", None)
    if callable(to_json):
        text = to_json()
        if isinstance(text, str):
            return text
    return json.dumps(obj, default=_json_default, sort_keys=True)
