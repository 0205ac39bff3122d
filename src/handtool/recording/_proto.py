"""Protobuf encoding of the stream channels (``/imu``, ``/hx711``, ``/polaris``).

Each stream channel gets a protobuf message type built from its first
sample, stored in the file as the channel's schema (a serialized
``FileDescriptorSet``, the ``protobuf`` schema encoding of MCAP), so
Foxglove and every MCAP tool decode it without handtool. Fields:
``counter`` (``int64``, the device's counter; the host receipt time is the
message's MCAP log time), then one field per sample field,
in order: a scalar as a singular field, an array as a packed repeated field
of its values in C order (the shape is in the channel's ``fields``
metadata). Types follow the dtype exactly (``double``, ``float``,
``sint32``/``sint64``, ``uint32``/``uint64``, ``bool``), so a sample reads
back bit for bit, NaN included; anything else (strings, objects) is a
``string`` holding JSON. Field names are the sample's with every character
that a protobuf name cannot hold replaced by ``_`` (``wrist/quaternion`` is
``wrist_quaternion``); the channel's ``fields`` metadata maps them back.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from typing import Any

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from .._json import jsonable

__all__ = ["StreamCodec", "decode_message", "message_class", "to_dict"]

_F = descriptor_pb2.FieldDescriptorProto
_TYPES = {
    "f8": _F.TYPE_DOUBLE,
    "f4": _F.TYPE_FLOAT,
    "f2": _F.TYPE_FLOAT,
    "i1": _F.TYPE_SINT32,
    "i2": _F.TYPE_SINT32,
    "i4": _F.TYPE_SINT32,
    "i8": _F.TYPE_SINT64,
    "u1": _F.TYPE_UINT32,
    "u2": _F.TYPE_UINT32,
    "u4": _F.TYPE_UINT32,
    "u8": _F.TYPE_UINT64,
    "b1": _F.TYPE_BOOL,
}
_PY = {"f": float, "i": int, "u": int, "b": bool}


def _proto_name(name: str, taken: set[str]) -> str:
    base = re.sub(r"[^A-Za-z0-9_]", "_", name) or "field"
    if not base[0].isalpha():
        base = "f_" + base
    out, n = base, 2
    while out in taken:
        out, n = f"{base}_{n}", n + 1
    taken.add(out)
    return out


def message_class(schema_name: str, schema_data: bytes) -> Any:
    """The protobuf message class of a ``protobuf`` MCAP schema.

    Each call builds its own descriptor pool, so schemas of different files
    (or channels) with the same name never clash.
    """
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema_data)
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(
        pool.FindMessageTypeByName(schema_name.lstrip("."))
    )


class StreamCodec:
    """Encodes one stream's samples as protobuf messages of a type of its own.

    Parameters
    ----------
    stream : str
        The stream's name (``"imu"``...); the message type is
        ``handtool.<stream>``.
    example : mapping of str to array-like
        One sample's fields: their names, dtypes and shapes.
    float32 : bool, default=False
        Store ``float64`` fields as protobuf ``float`` (32 bits): half the
        bytes, and far below what the devices resolve (the BNO055's unit is
        2**-14, the Polaris reports float32 or 0.01 mm); they read back as
        ``float64`` holding the ``float32`` value.

    Attributes
    ----------
    schema_name : str
    schema_data : bytes
        The ``FileDescriptorSet`` of the message type.
    proto_names : dict of str to str
        Sample field name to protobuf field name.

    Examples
    --------
    >>> c = StreamCodec("polaris", {"tool/quaternion": np.array([1.0, 0, 0, np.nan])})
    >>> c.schema_name, c.proto_names
    ('handtool.polaris', {'tool/quaternion': 'tool_quaternion'})
    >>> msg = c.message_class.FromString(c.encode(2, {"tool/quaternion": [1.0, 0, 0, np.nan]}))
    >>> msg.counter, list(msg.tool_quaternion)
    (2, [1.0, 0.0, 0.0, nan])
    """

    def __init__(
        self, stream: str, example: Mapping[str, Any], *, float32: bool = False
    ) -> None:
        taken = {"counter"}
        type_name = _proto_name(stream, set())
        self.schema_name = f"handtool.{type_name}"
        msg = descriptor_pb2.DescriptorProto(name=type_name)
        msg.field.add(
            name="counter", number=1, type=_F.TYPE_INT64, label=_F.LABEL_OPTIONAL
        )
        # (field, proto name, kind: "scalar"/"array"/"json", python type)
        self._plan: list[tuple[str, str, str, Any, Any]] = []
        self.proto_names: dict[str, str] = {}
        for k, (field, value) in enumerate(example.items()):
            arr = np.asarray(value)
            pname = _proto_name(field, taken)
            self.proto_names[field] = pname
            code = f"{arr.dtype.kind}{arr.dtype.itemsize}"
            ptype = _TYPES.get(code)
            if float32 and code == "f8":
                ptype = _F.TYPE_FLOAT
            if ptype is None:
                kind, ptype, dtype = "json", _F.TYPE_STRING, None
            else:
                kind = "scalar" if arr.ndim == 0 else "array"
                dtype = arr.dtype
            label = _F.LABEL_REPEATED if kind == "array" else _F.LABEL_OPTIONAL
            f = msg.field.add(name=pname, number=k + 2, type=ptype, label=label)
            if kind == "array":
                f.options.packed = True
            self._plan.append((field, pname, kind, dtype, _PY.get(arr.dtype.kind)))
        fd = descriptor_pb2.FileDescriptorProto(
            name=f"handtool/{type_name}.proto", package="handtool", syntax="proto3"
        )
        fd.message_type.append(msg)
        self.schema_data = descriptor_pb2.FileDescriptorSet(
            file=[fd]
        ).SerializeToString()
        self.message_class = message_class(self.schema_name, self.schema_data)

    def encode(self, counter: int, fields: Mapping[str, Any]) -> bytes:
        """One sample as the bytes of its protobuf message."""
        msg = self.message_class(counter=int(counter))
        for field, pname, kind, dtype, py in self._plan:
            value = fields[field]
            if kind == "array":
                arr = np.asarray(value, dtype=dtype)
                getattr(msg, pname).extend(arr.ravel().tolist())
            elif kind == "scalar":
                setattr(msg, pname, py(value))
            else:
                setattr(msg, pname, json.dumps(jsonable(value)))
        return msg.SerializeToString()


_CLASSES: dict[tuple[str, bytes], Any] = {}


def to_dict(msg: Any) -> dict[str, Any]:
    """A protobuf message as plain data, every field present.

    Timestamps become ``{"sec", "nsec"}`` as in Foxglove's JSON schemas;
    repeated fields become lists.
    """
    desc = msg.DESCRIPTOR
    if desc.full_name == "google.protobuf.Timestamp":
        return {"sec": msg.seconds, "nsec": msg.nanos}
    if desc.full_name == "google.protobuf.Duration":
        return {"sec": msg.seconds, "nsec": msg.nanos}
    out: dict[str, Any] = {}
    for f in desc.fields:
        value = getattr(msg, f.name)
        repeated = (
            f.is_repeated if hasattr(f, "is_repeated") else f.label == f.LABEL_REPEATED
        )
        if f.message_type is not None:
            out[f.name] = [to_dict(v) for v in value] if repeated else to_dict(value)
        else:
            out[f.name] = list(value) if repeated else value
    return out


def decode_message(
    schema_name: str,
    schema_encoding: str,
    schema_data: bytes,
    message_encoding: str,
    data: bytes,
) -> Any:
    """The plain data of one message of a handtool recording.

    ``json`` messages are parsed; ``protobuf`` ones are decoded with the
    message type their schema describes (:func:`to_dict`).

    Examples
    --------
    >>> c = StreamCodec("hx711", {"counts": np.int32(0)})
    >>> decode_message(c.schema_name, "protobuf", c.schema_data, "protobuf",
    ...                c.encode(1, {"counts": -5}))
    {'counter': 1, 'counts': -5}
    >>> decode_message("x", "jsonschema", b"{}", "json", b'{"a": 1}')
    {'a': 1}
    """
    if message_encoding == "json":
        return json.loads(data)
    if message_encoding != "protobuf" or schema_encoding != "protobuf":
        raise ValueError(
            f"cannot decode {message_encoding!r} messages with a {schema_encoding!r} "
            "schema; handtool writes json and protobuf."
        )
    key = (schema_name, bytes(schema_data))
    cls = _CLASSES.get(key)
    if cls is None:
        cls = _CLASSES[key] = message_class(schema_name, schema_data)
    return to_dict(cls.FromString(data))
