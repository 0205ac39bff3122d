"""JSON schemas of the channels a handtool recording holds.

Every channel uses the ``jsonschema`` schema encoding and ``json`` messages,
so any MCAP tool can read them without handtool. Two families:

- handtool's own stream channels (``/imu``, ``/hx711``, ``/polaris``): one
  message per device sample, ``{"counter": ..., "host_ns": ..., <field>:
  ...}`` with the field names of :mod:`handtool.timeseries`. Their schema is
  built from the first sample, so a driver that adds a field is recorded
  without a change here. Non-finite floats (a tool the camera cannot see) are
  written as ``null``: JSON has no NaN.
- Foxglove's well-known schemas (``foxglove.FrameTransforms``,
  ``foxglove.PoseInFrame``, ``foxglove.Log``), so Foxglove's 3D and Log
  panels show the hand skeleton, the tracked tools and each device's
  corrupt-line log. The schemas here are written from Foxglove's published
  field lists; only the fields handtool fills are required.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"
#: Recording format version, in the session metadata; bump on any change a
#: reader must know about.
FORMAT_VERSION = "1"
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

_DESCRIPTIONS: dict[str, str] = {
    "quaternion": "orientation as (w, x, y, z), scalar first; null where missing",
    "calibration": "BNO055 calibration levels sys, gyro, accel, mag (0-3)",
    "valid": "sensor delivered a real orientation this frame",
    "device_time_us": "the device's own clock, microseconds",
    "counts": "raw HX711 ADC counts (24-bit two's complement)",
    "translation": "position (x, y, z) in the camera frame, mm; null where missing",
    "error": "RMS marker fit error, mm; null where missing",
    "status": "NDI port status bits",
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


def _json_type(kind: str) -> Any:
    if kind == "b":
        return "boolean"
    if kind in "iu":
        return "integer"
    if kind == "f":
        return ["number", "null"]
    return ["string", "number", "integer", "boolean", "null"]


def _array_schema(arr: np.ndarray) -> dict[str, Any]:
    node: dict[str, Any] = {"type": _json_type(arr.dtype.kind)}
    for size in reversed(arr.shape):
        node = {"type": "array", "items": node, "minItems": size, "maxItems": size}
    return node


def stream_schema(stream: str, fields: dict[str, Any]) -> dict[str, Any]:
    """The JSON schema of one stream channel, built from an example sample.

    Parameters
    ----------
    stream : str
        Stream name, e.g. ``"imu"``.
    fields : dict of str to array-like
        One sample's fields, as a frame's ``stream_records()`` gives them.

    Returns
    -------
    schema : dict
        A JSON schema (draft 2020-12) object.

    Examples
    --------
    >>> s = stream_schema("hx711", {"counts": 1200})
    >>> s["properties"]["counts"]["type"], s["required"]
    ('integer', ['counter', 'host_ns', 'counts'])
    """
    props: dict[str, Any] = {
        "counter": {"type": "integer", "description": "the device's own counter"},
        "host_ns": {
            "type": "integer",
            "description": "host time.monotonic_ns() at receipt",
        },
    }
    for key, value in fields.items():
        node = _array_schema(np.asarray(value))
        leaf = key.rsplit("/", 1)[-1]
        if leaf in _DESCRIPTIONS:
            node["description"] = _DESCRIPTIONS[leaf]
        unit = unit_of(stream, key)
        if unit:
            node["unit"] = unit
        props[key] = node
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": f"handtool.{stream}",
        "type": "object",
        "properties": props,
        "required": list(props),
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
_VECTOR3 = _obj({k: {"type": "number"} for k in "xyz"}, "metres")
_QUATERNION = _obj({k: {"type": "number"} for k in "xyzw"}, "x, y, z, w")
_POSE = _obj({"position": _VECTOR3, "orientation": _QUATERNION})
_FRAME_TRANSFORM = _obj(
    {
        "timestamp": _TIME,
        "parent_frame_id": {"type": "string"},
        "child_frame_id": {"type": "string"},
        "translation": _VECTOR3,
        "rotation": _QUATERNION,
    },
    "A transform between two reference frames in 3D space",
)

FOXGLOVE_SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.FrameTransforms": {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "foxglove.FrameTransforms",
        **_obj({"transforms": {"type": "array", "items": _FRAME_TRANSFORM}}),
    },
    "foxglove.PoseInFrame": {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "foxglove.PoseInFrame",
        **_obj({"timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE}),
    },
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
