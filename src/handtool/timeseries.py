"""Timestamped device streams: the plain data object between pipeline stages.

A :class:`Stream` is what a device produced over a session, as arrays: the
host ``time.monotonic_ns()`` at receipt of every sample, the device's own
counter for it (board sequence number, HX711 sample counter, NDI frame
number), and named fields whose first axis runs over samples, each with a
unit. The simulator produces streams, the recorder reads them back from MCAP
files, and the alignment consumes them, so every stage can be tested alone.

Field naming conventions used across handtool:

- ``imu`` stream: ``quaternion`` (n, n_sensors, 4) w-first unit quaternions,
  ``calibration`` (n, n_sensors, 4) uint8 sys/gyro/accel/mag levels 0-3,
  ``valid`` (n, n_sensors) bool, ``device_time_us`` (n,) int64.
- ``hx711`` stream: ``counts`` (n,) int32 raw ADC counts.
- ``polaris`` stream: for each tool ``<tool>/quaternion`` (n, 4) w-first,
  ``<tool>/translation`` (n, 3) mm, ``<tool>/error`` (n,) mm RMS, and
  ``<tool>/status`` (n,) uint32 port status; a missing tool is NaN.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["Stream"]


@dataclass(eq=False)
class Stream:
    """Samples of one device stream as arrays.

    Parameters
    ----------
    name : str
        Stream name, e.g. ``"imu"``, ``"hx711"``, ``"polaris"``.
    host_ns : array-like of int64, shape (n,)
        Host ``time.monotonic_ns()`` at receipt of each sample.
    counter : array-like of int64, shape (n,)
        The device's own counter for each sample.
    fields : mapping of str to array-like
        Named arrays, each with ``n`` rows on its first axis.
    units : mapping of str to str, default={}
        Unit of each field (``"deg"``, ``"mm"``, ``"counts"``, ``"1"``...).
    meta : mapping, default={}
        Anything else worth keeping (nominal rate, device info...).

    Examples
    --------
    >>> s = Stream(name="hx711", host_ns=[0, 100_000_000], counter=[7, 8],
    ...            fields={"counts": [1200, 1215]}, units={"counts": "counts"})
    >>> len(s), s["counts"].tolist()
    (2, [1200, 1215])
    >>> s.select(s["counts"] > 1210).counter.tolist()
    [8]
    """

    name: str
    host_ns: NDArray[np.int64]
    counter: NDArray[np.int64]
    fields: dict[str, NDArray[Any]] = field(default_factory=dict)
    units: dict[str, str] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.host_ns = np.asarray(self.host_ns, dtype=np.int64)
        self.counter = np.asarray(self.counter, dtype=np.int64)
        n = self.host_ns.shape[0] if self.host_ns.ndim == 1 else -1
        if self.host_ns.ndim != 1 or self.counter.shape != (n,):
            raise ValueError(
                f"stream {self.name!r}: host_ns and counter must be 1-D of one "
                f"length, got shapes {self.host_ns.shape!r} and "
                f"{self.counter.shape!r}."
            )
        fields = {}
        for key, value in dict(self.fields).items():
            arr = np.asarray(value)
            if arr.ndim == 0 or arr.shape[0] != n:
                raise ValueError(
                    f"stream {self.name!r}: field {key!r} has shape {arr.shape!r}, "
                    f"but the stream has {n} samples."
                )
            fields[key] = arr
        self.fields = fields
        self.units = dict(self.units)
        self.meta = dict(self.meta)

    def __len__(self) -> int:
        return int(self.host_ns.shape[0])

    def __getitem__(self, key: str) -> NDArray[Any]:
        try:
            return self.fields[key]
        except KeyError:
            raise KeyError(
                f"stream {self.name!r} has no field {key!r}; fields: "
                f"{sorted(self.fields)!r}."
            ) from None

    def __contains__(self, key: object) -> bool:
        return key in self.fields

    def __repr__(self) -> str:
        return (
            f"Stream(name={self.name!r}, n={len(self)}, fields={sorted(self.fields)!r})"
        )

    @property
    def t(self) -> NDArray[np.float64]:
        """Host time in seconds since the first sample."""
        if len(self) == 0:
            return np.empty(0)
        return (self.host_ns - self.host_ns[0]) / 1e9

    def select(self, index: ArrayLike) -> Stream:
        """A new stream of the samples picked by a mask, slice or indices."""
        idx = index if isinstance(index, slice) else np.asarray(index)
        return Stream(
            name=self.name,
            host_ns=self.host_ns[idx],
            counter=self.counter[idx],
            fields={k: v[idx] for k, v in self.fields.items()},
            units=self.units,
            meta=self.meta,
        )

    @classmethod
    def concatenate(cls, streams: list[Stream] | tuple[Stream, ...]) -> Stream:
        """Join streams of the same name and fields, in the order given."""
        if not streams:
            raise ValueError("need at least one stream to concatenate.")
        first = streams[0]
        keys = set(first.fields)
        for s in streams[1:]:
            if s.name != first.name or set(s.fields) != keys:
                raise ValueError(
                    f"cannot join stream {s.name!r} with fields {sorted(s.fields)!r} "
                    f"to {first.name!r} with fields {sorted(keys)!r}."
                )
        return cls(
            name=first.name,
            host_ns=np.concatenate([s.host_ns for s in streams]),
            counter=np.concatenate([s.counter for s in streams]),
            fields={k: np.concatenate([s.fields[k] for s in streams]) for k in keys},
            units=first.units,
            meta=first.meta,
        )

    def with_fields(
        self, extra: Mapping[str, ArrayLike], units: Mapping[str, str] | None = None
    ) -> Stream:
        """A copy with fields added or replaced."""
        return Stream(
            name=self.name,
            host_ns=self.host_ns,
            counter=self.counter,
            fields={**self.fields, **dict(extra)},
            units={**self.units, **dict(units or {})},
            meta=self.meta,
        )
