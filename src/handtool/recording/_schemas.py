"""Units and descriptions of the stream fields, and the JSON schemas of the JSON channels.

The device stream channels are protobuf (see :mod:`._proto`; files of
format 1 had JSON messages there, which the reader still reads). The
channels that stay JSON, in the ``jsonschema`` schema encoding, are the
logs (``foxglove.Log`` with the rejected bytes), ``/stats`` and
``/glove/imus``: rare, small messages any MCAP tool reads without handtool.
The ``foxglove.Log`` schema here is written from Foxglove's published field
list; only the fields handtool fills are required.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"
#: Recording format version, in the session metadata; bump on any change a
#: reader must know about.
FORMAT_VERSION = "2"
PROFILE = ""
LIBRARY = "handtool-recording"

#: Units of the fields named in :mod:`handtool.timeseries`, by stream and
#: field (a ``"*/"`` prefix matches any tool of the Polaris stream).
DEFAULT_UNITS: dict[str, dict[str, str]] = {
    "imu": {
        "quaternion": "1",
        "calibration": "level",
        "valid": "bool",
        "device_time_us": "us",
    },
    "hx711": {"counts": "counts", "device_time_us": "us"},
    "polaris": {
        "*/quaternion": "1",
        "*/translation": "mm",
        "*/error": "mm",
        "*/status": "bitmask",
    },
}


def unit_of(stream: str, field: str) -> str:
    """Unit of ``field`` in ``stream`` from :data:`DEFAULT_UNITS`, or ``""``.

    Examples
    --------
    >>> unit_of("polaris", "tool/translation"), unit_of("imu", "quaternion")
    ('mm', '1')
    >>> unit_of("custom", "x")
    ''
    """
    table = DEFAULT_UNITS.get(stream, {})
    if field in table:
        return table[field]
    if "/" in field:
        return table.get("*/" + field.rsplit("/", 1)[1], "")
    return ""


def describe_field(value: Any) -> dict[str, Any]:
    """dtype and per-sample shape of one field value, for channel metadata."""
    arr = np.asarray(value)
    return {
        "dtype": arr.dtype.str if arr.dtype.kind != "O" else "|O",
        "shape": list(arr.shape),
    }


def _obj(properties: dict[str, Any], description: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {
        "type": "object",
        "properties": properties,
        "required": list(properties),
    }
    if description:
        out["description"] = description
    return out


_TIME = _obj(
    {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0},
    },
    "host monotonic clock",
)
FOXGLOVE_SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.Log": {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "foxglove.Log",
        **_obj(
            {
                "timestamp": _TIME,
                "level": {
                    "type": "integer",
                    "description": "0 unknown, 1 debug, 2 info, 3 warning, "
                    "4 error, 5 fatal",
                },
                "message": {"type": "string"},
                "name": {"type": "string"},
                "file": {"type": "string"},
                "line": {"type": "integer", "minimum": 0},
            }
        ),
    },
}
# The corrupt-line log adds the raw bytes (base64) and the host time, so it
# reads back exactly; Foxglove ignores properties it does not know.
FOXGLOVE_SCHEMAS["foxglove.Log"]["properties"].update(
    {
        "host_ns": {"type": "integer", "description": "host time.monotonic_ns()"},
        "reason": {"type": "string", "description": "why the input was rejected"},
        "raw_b64": {"type": "string", "description": "the rejected bytes, base64"},
    }
)


def schema_bytes(schema: dict[str, Any]) -> bytes:
    """Compact UTF-8 JSON of a schema, as stored in the MCAP Schema record."""
    return json.dumps(schema, separators=(",", ":")).encode()
