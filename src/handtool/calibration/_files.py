"""Calibration files: JSON with a kind and a version."""

from __future__ import annotations

import datetime as _dt
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..exceptions import CalibrationError

_JAW_KIND, _POSE_KIND, _FILE_VERSION = (
    "handtool.jaw_calibration",
    "handtool.static_pose",
    1,
)


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def _check_kind(data: Any, kind: str) -> None:
    if not isinstance(data, dict) or data.get("kind") != kind:
        got = data.get("kind") if isinstance(data, dict) else type(data).__name__
        raise CalibrationError(f"not a {kind!r} file (kind={got!r}).")
    if data.get("version") != _FILE_VERSION:
        raise CalibrationError(
            f"{kind} file version {data.get('version')!r} is not supported (this "
            f"handtool reads version {_FILE_VERSION}); upgrade handtool."
        )


def _save(data: dict[str, Any], path: str | Path) -> Path:
    path = Path(path)
    path.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    return path


def _load(build: Callable[[dict[str, Any]], Any], path: str | Path) -> Any:
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as err:
        raise CalibrationError(f"cannot parse {str(path)!r} as JSON: {err}") from err
    try:
        return build(data)
    except CalibrationError as err:
        raise CalibrationError(f"{str(path)!r}: {err}") from err
