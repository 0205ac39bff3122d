"""Reading and writing hand models: plain dicts, JSON and TOML files."""

from __future__ import annotations

import json
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..exceptions import HandModelError

if TYPE_CHECKING:
    from ._model import HandModel

_KEYS = {"name", "sensors", "joints", "reference_sensor"}


def model_to_dict(model: HandModel) -> dict[str, Any]:
    """Plain-data form of a model (see :meth:`HandModel.to_dict`)."""
    sensors = []
    for s in model.sensors:
        entry: dict[str, Any] = {"name": s.name}
        if s.parent is not None:
            entry["parent"] = s.parent
        if s.description:
            entry["description"] = s.description
        sensors.append(entry)
    joints = []
    for j in model.joints:
        entry = {
            "name": j.name,
            "parent": j.parent,
            "child": j.child,
            "component": j.component,
            "seq": j.seq,
            "range_deg": [float(j.range_deg[0]), float(j.range_deg[1])],
        }
        if j.description:
            entry["description"] = j.description
        joints.append(entry)
    return {
        "name": model.name,
        "sensors": sensors,
        "joints": joints,
        "reference_sensor": model.reference_sensor or "",
    }


def model_from_dict(cls: type[HandModel], data: Mapping[str, Any]) -> HandModel:
    """Build a model from :func:`model_to_dict`'s form (see :meth:`HandModel.from_dict`)."""
    from ._model import Joint, Sensor

    unknown = set(data) - _KEYS
    if unknown:
        raise HandModelError(
            f"unknown keys {sorted(unknown)!r} in hand model; expected "
            "'name', 'sensors', 'joints' and optionally 'reference_sensor'."
        )
    try:
        sensors = [Sensor(**dict(s)) for s in data["sensors"]]
        joints = []
        for j in data["joints"]:
            j = dict(j)
            if "range_deg" in j:
                j["range_deg"] = tuple(float(v) for v in j["range_deg"])
            joints.append(Joint(**j))
    except KeyError as err:
        raise HandModelError(f"hand model lacks the key {err}.") from None
    except TypeError as err:
        raise HandModelError(f"bad entry in hand model: {err}.") from None
    return cls(
        sensors=tuple(sensors),
        joints=tuple(joints),
        reference_sensor=data.get("reference_sensor") or None,
        name=str(data.get("name", "custom")),
    )


def write_model(model: HandModel, path: str | Path) -> Path:
    """Write a model as TOML (``.toml``) or JSON (any other suffix)."""
    path = Path(path)
    data = model_to_dict(model)
    text = (
        _to_toml(data)
        if path.suffix.lower() == ".toml"
        else json.dumps(data, indent=2) + "\n"
    )
    path.write_text(text, encoding="utf-8")
    return path


def read_model(cls: type[HandModel], path: str | Path) -> HandModel:
    """Read a model file written by :func:`write_model`."""
    path = Path(path)
    text = path.read_text(encoding="utf-8")
    try:
        data = (
            tomllib.loads(text) if path.suffix.lower() == ".toml" else json.loads(text)
        )
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as err:
        raise HandModelError(f"cannot parse hand model {str(path)!r}: {err}") from err
    return model_from_dict(cls, data)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a valid TOML basic string
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _to_toml(data: Mapping[str, Any]) -> str:
    lines = []
    tables = {
        k: v
        for k, v in data.items()
        if isinstance(v, list) and v and isinstance(v[0], dict)
    }
    for k, v in data.items():
        if k not in tables:
            lines.append(f"{k} = {_toml_value(v)}")
    for k, rows in tables.items():
        for row in rows:
            lines.append("")
            lines.append(f"[[{k}]]")
            lines.extend(f"{rk} = {_toml_value(rv)}" for rk, rv in row.items())
    return "\n".join(lines) + "\n"
