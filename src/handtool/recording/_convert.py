"""Writing streams you already have (a simulation, a conversion) to a session file."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..hand import HandModel
from ..timeseries import Stream
from ._status import write_start_metadata
from ._writer import SessionWriter

__all__ = ["write_session"]


def write_session(
    path: str | Path,
    streams: Mapping[str, Stream] | Sequence[Stream],
    *,
    metadata: Mapping[str, Mapping[str, Any]] | None = None,
    hand_model: HandModel | None = None,
    calibrations: Mapping[str, Any] | None = None,
    notes: str = "",
    **options: Any,
) -> Path:
    """Write streams you already have to a session file, in time order.

    Parameters
    ----------
    path : str or Path
        The ``.mcap`` file to create.
    streams : mapping of str to Stream, or sequence of Stream
        The streams; a mapping's keys are the device names.
    metadata : mapping of str to mapping, optional
        Extra MCAP metadata records, by name.
    hand_model : HandModel, optional
        Stored in the file and used for the skeleton view.
    calibrations : mapping of str to object, optional
        Stored as ``calibration/<name>.json`` (see
        :class:`~handtool.recording.Recorder`).
    notes : str, default=""
    **options
        Passed to :class:`SessionWriter` (``overwrite``, ``foxglove``...).

    Returns
    -------
    path : Path

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from handtool.recording import read_session
    >>> s = Stream(name="hx711", host_ns=[0, 100], counter=[1, 2],
    ...            fields={"counts": np.array([5, 6], np.int32)})
    >>> with tempfile.TemporaryDirectory() as d:
    ...     p = write_session(pathlib.Path(d) / "s.mcap", [s])
    ...     rec = read_session(p)
    ...     rec.streams["hx711"]["counts"].tolist(), rec.report.complete
    ([5, 6], True)
    """
    items = (
        list(streams.items())
        if isinstance(streams, Mapping)
        else [(None, s) for s in streams]
    )
    writer = SessionWriter(path, hand_model=hand_model, **options).open()
    try:
        write_start_metadata(writer, notes=notes, calibrations=calibrations)
        for name, data in (metadata or {}).items():
            writer.write_metadata(name, data)
        order = []
        for k, (_, s) in enumerate(items):
            order.append(
                np.stack([s.host_ns, np.full(len(s), k), np.arange(len(s))], axis=1)
            )
        if order:
            allrows = np.concatenate(order)
            allrows = allrows[np.lexsort((allrows[:, 2], allrows[:, 0]))]
            for _, k, i in allrows:
                device, s = items[int(k)]
                fields = {f: v[i] for f, v in s.fields.items()}
                writer.write_sample(
                    s.name,
                    int(s.host_ns[i]),
                    int(s.counter[i]),
                    fields,
                    device=device,
                    units=s.units,
                    meta=s.meta,
                )
    finally:
        writer.close()
    return writer.path
