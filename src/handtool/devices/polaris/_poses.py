"""Marker motion for the Polaris emulator: a default loop and stream playback."""

from __future__ import annotations

import os
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from ...timeseries import Stream

__all__ = ["default_poses", "load_poses"]


def default_poses(*, seconds: float = 10.0, rate: float = 60.0) -> Stream:
    """A looping motion of the ``wrist`` and ``tool`` markers.

    The wrist sways about 1 m in front of the camera; the tool turns about
    the wrist by up to 30 deg in roll, pitch and yaw. Quaternions are
    (w, x, y, z), scalar first; translations in mm.

    Returns
    -------
    Stream
        Named ``"polaris"`` with the fields of :mod:`handtool.timeseries`.

    Examples
    --------
    >>> s = default_poses(seconds=1)
    >>> len(s), s["tool/quaternion"].shape
    (60, (60, 4))
    """
    t = np.arange(round(seconds * rate)) / rate
    w = 2 * np.pi * t / seconds
    wrist_r = Rotation.from_euler(
        "zyx", np.c_[20 * np.sin(w), 10 * np.sin(2 * w), 5 * np.cos(w)], degrees=True
    )
    wrist_p = np.c_[50 * np.sin(w), 30 * np.cos(w), np.full_like(t, -1000.0)]
    rel = Rotation.from_euler(
        "xyz",
        np.c_[30 * np.sin(w), 20 * np.sin(3 * w), 25 * np.cos(2 * w)],
        degrees=True,
    )
    tool_r = wrist_r * rel
    tool_p = wrist_p + wrist_r.apply([0.0, 0.0, 100.0])
    n = len(t)
    fields: dict[str, Any] = {}
    for name, r, p in (("wrist", wrist_r, wrist_p), ("tool", tool_r, tool_p)):
        fields[f"{name}/quaternion"] = r.as_quat(scalar_first=True)
        fields[f"{name}/translation"] = p
        fields[f"{name}/error"] = np.full(n, 0.15)
        fields[f"{name}/status"] = np.zeros(n, np.uint32)
    units = {
        k: {"quaternion": "1", "translation": "mm", "error": "mm", "status": "1"}[
            k.split("/")[1]
        ]
        for k in fields
    }
    return Stream(
        name="polaris",
        host_ns=(t * 1e9).astype(np.int64),
        counter=np.arange(n),
        fields=fields,
        units=units,
        meta={"rate_hz": rate},
    )


def load_poses(path: str | os.PathLike[str]) -> Stream:
    """A ``polaris`` stream from an ``.npz`` file, for :class:`PolarisEmulator`.

    The file holds ``host_ns``, optionally ``counter``, and
    ``<tool>/quaternion``, ``<tool>/translation``... arrays (the fields of a
    ``polaris`` stream); ``handtool emulate polaris --poses FILE`` plays it.
    """
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    if "host_ns" not in arrays:
        raise ValueError(
            f"{str(path)!r} has no 'host_ns' array; it has {sorted(arrays)!r}."
        )
    host_ns = arrays.pop("host_ns")
    counter = arrays.pop("counter", np.arange(len(host_ns)))
    return Stream(name="polaris", host_ns=host_ns, counter=counter, fields=arrays)


class _Bodies:
    """Marker bodies played back from a ``polaris`` stream."""

    def __init__(self, stream: Stream, rate: float) -> None:
        names = sorted(
            k[: -len("/quaternion")] for k in stream.fields if k.endswith("/quaternion")
        )
        if not names:
            raise ValueError(
                f"poses stream {stream.name!r} has no '<tool>/quaternion' field; fields: "
                f"{sorted(stream.fields)!r}."
            )
        n = len(stream)
        if n == 0:
            raise ValueError("poses stream has no samples.")
        self.names = names
        t = stream.t
        if n > 1 and np.all(np.diff(t) > 0):
            self.times = t
            self.duration = float(t[-1] + np.median(np.diff(t)))
        else:
            self.times = np.arange(n) / rate
            self.duration = n / rate
        self.q = {
            k: np.asarray(stream[f"{k}/quaternion"], float).reshape(n, 4) for k in names
        }
        self.p = {k: self._get(stream, f"{k}/translation", (n, 3), 0.0) for k in names}
        self.e = {k: self._get(stream, f"{k}/error", (n,), 0.1) for k in names}
        self.s = {
            k: self._get(stream, f"{k}/status", (n,), 0).astype(np.int64) for k in names
        }

    @staticmethod
    def _get(
        stream: Stream, key: str, shape: tuple[int, ...], fill: float
    ) -> np.ndarray:
        if key in stream:
            return np.asarray(stream[key], float).reshape(shape)
        return np.full(shape, fill)

    def index(self, t: float, loop: bool) -> int:
        if loop:
            t = t % self.duration
        i = int(np.searchsorted(self.times, t, side="right")) - 1
        return min(max(i, 0), len(self.times) - 1)
