"""Polaris frames: the pose of every named tool in one camera frame."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._base import Frame
from ._codec import ToolRecord

__all__ = ["PolarisFrame", "ToolPose"]

_NAN4 = np.full(4, np.nan)
_NAN3 = np.full(3, np.nan)
_NAN4.setflags(write=False)
_NAN3.setflags(write=False)


@dataclass(frozen=True, slots=True)
class ToolPose:
    """One tool in one camera frame.

    Attributes
    ----------
    quaternion : ndarray of shape (4,)
        Rotation tool -> camera as (w, x, y, z), scalar first; NaN when the
        tool was not seen.
    translation : ndarray of shape (3,)
        Tool origin in camera coordinates, mm; NaN when not seen.
    error : float
        RMS marker fit error in mm; NaN when not seen.
    status : int
        The 32-bit NDI port status (0x01 occupied, 0x10 initialised, 0x20
        enabled, 0x40 out of volume, 0x80 partly out of volume, 0x200 IR
        interference...); 0 when disabled.
    state : {"ok", "missing", "disabled", "unoccupied", "absent"}
        As reported; ``"absent"`` when the reply did not list the handle.
    handle : int
        The port handle.
    frame : int
        The camera frame number of this tool's data, -1 if none.
    """

    quaternion: NDArray[np.float64]
    translation: NDArray[np.float64]
    error: float
    status: int
    state: str
    handle: int
    frame: int = -1

    @property
    def visible(self) -> bool:
        """Whether the pose is a measurement (``state == "ok"``)."""
        return self.state == "ok"

    @classmethod
    def from_record(cls, record: ToolRecord | None, handle: int) -> ToolPose:
        if record is None:
            return cls(_NAN4, _NAN3, math.nan, 0, "absent", handle)
        if record.state == "ok":
            return cls(
                np.array(record.quaternion, dtype=float),
                np.array(record.translation, dtype=float),
                float(record.error),
                record.port_status,
                "ok",
                handle,
                record.frame,
            )
        return cls(
            _NAN4,
            _NAN3,
            math.nan,
            record.port_status,
            record.state,
            handle,
            record.frame,
        )


@dataclass(frozen=True, slots=True)
class PolarisFrame(Frame):
    """One camera frame: the pose of every named tool.

    Attributes
    ----------
    host_ns : int
        Host ``time.monotonic_ns()`` when the reply was complete.
    counter : int
        The NDI frame number (60 Hz on a Polaris); frames come out in
        increasing order, repeats removed.
    tools : mapping of str to ToolPose
        In the order the tools were given.
    system_status : int
        The reply's 16-bit system status.
    """

    tools: Mapping[str, ToolPose]
    system_status: int = 0

    def __getitem__(self, tool: str) -> ToolPose:
        try:
            return self.tools[tool]
        except KeyError:
            raise KeyError(
                f"frame has no tool {tool!r}; tools: {list(self.tools)!r}."
            ) from None

    def stream_records(self) -> dict[str, tuple[int, dict[str, Any]]]:
        """``{"polaris": (frame_number, {"<tool>/quaternion": ..., ...})}``.

        Fields per tool: ``quaternion`` (4,) w-first, ``translation`` (3,) mm,
        ``error`` mm RMS, ``status`` uint32 port status; NaN when not seen.
        """
        fields: dict[str, Any] = {}
        for name, pose in self.tools.items():
            fields[f"{name}/quaternion"] = pose.quaternion
            fields[f"{name}/translation"] = pose.translation
            fields[f"{name}/error"] = pose.error
            fields[f"{name}/status"] = np.uint32(pose.status)
        return {"polaris": (self.counter, fields)}


def _parse_tools(value: Any) -> dict[str, Any]:
    if isinstance(value, str) and value.strip() == "emulated":
        from ._rom import emulated_tools

        return dict(emulated_tools())
    if isinstance(value, str):  # from a URL: "wrist=a.rom,tool=b.rom"
        pairs = [p.partition("=") for p in value.split(",") if p]
        if not pairs or any(
            not name or not sep or not path for name, sep, path in pairs
        ):
            raise ValueError(
                f"tools={value!r}: in a URL write tools as 'name=path.rom,name=path.rom' "
                "(or tools=emulated for the emulator's own tools)."
            )
        value = {name.strip(): path.strip() for name, _, path in pairs}
    if not isinstance(value, Mapping) or not value:
        raise ValueError(
            f"tools must map tool names to .rom files, e.g. {{'wrist': 'wrist.rom', "
            f"'tool': 'tool.rom'}}; got {value!r}."
        )
    for name in value:
        if not isinstance(name, str) or not name or "/" in name:
            raise ValueError(
                f"tool names must be non-empty strings without '/', got {name!r}."
            )
    return dict(value)
