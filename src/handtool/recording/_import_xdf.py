"""XDF files (Lab Streaming Layer's LabRecorder) as logged channels, read with pyxdf.

Streams equivalent to the study's topics, by name: ``imu_pub_array`` (12 x
3 Euler angles, or 12 x 4 quaternion values x, y, z, w, per sample),
``hand_joints_array`` (the 15 joint angles and the jaw) and one stream per
tracked tool, ``Tool``, ``Wrist``, ``Box`` (position x, y, z then 3 Euler
angles, or then a quaternion x, y, z, w). Which layout a stream has follows
from its channel count. Time stamps are pyxdf's, synchronised to the
recording computer's clock with the clock offsets the file carries and
with clock resets handled.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ._import_mapping import Channel, ImportOptions, jaw_channel, parse_channel_spec
from ._import_quality import ImportReport, fix_times

__all__ = ["DEFAULT_STREAMS", "read_xdf"]

DEFAULT_STREAMS = {
    "imu": "imu_pub_array",
    "joints": "hand_joints_array",
    "tool": "Tool",
    "wrist": "Wrist",
    "box": "Box",
}
DEFAULT_JAW = "hand_joints_array[15]"


def _info(stream: dict[str, Any], key: str) -> str:
    value = stream.get("info", {}).get(key, [""])
    return str(value[0] if isinstance(value, list) and value else value)


def _layout(role: str, width: int, n_sensors: int, name: str) -> str:
    if role == "imu":
        layouts = {3 * n_sensors: "euler", 4 * n_sensors: "quaternion-xyzw"}
    elif role in ("joints", "jaw"):
        return "array"
    else:
        layouts = {6: "euler", 7: "quaternion-xyzw"}
    if width not in layouts:
        raise ValueError(
            f"stream {name!r} ({role}) has {width} channels; handtool reads "
            + " or ".join(f"{k} ({v})" for k, v in layouts.items())
            + "."
        )
    return layouts[width]


def read_xdf(
    path: str | Path, opts: ImportOptions, report: ImportReport
) -> list[Channel]:
    """Logged channels of the study-equivalent streams (or those named) of one XDF file."""
    try:
        import pyxdf
    except ImportError as err:
        raise ImportError(
            "reading XDF files needs pyxdf: pip install 'handtool[import]'."
        ) from err

    p = Path(path)
    streams, _ = pyxdf.load_xdf(
        str(p),
        synchronize_clocks=True,
        handle_clock_resets=True,
        dejitter_timestamps=False,
    )
    by_name: dict[str, dict[str, Any]] = {}
    for s in streams:
        name = _info(s, "name")
        if name in by_name:
            raise ValueError(
                f"{p.name}: two streams are named {name!r}; handtool tells streams "
                "apart by name."
            )
        by_name[name] = s
    roles = opts.roles(DEFAULT_STREAMS)
    jaw_name, jaw_index = parse_channel_spec(opts.jaw_channel or DEFAULT_JAW)
    if jaw_name not in by_name:
        raise ValueError(
            f"{p.name}: no jaw stream {jaw_name!r}; give --jaw-channel STREAM[CHANNEL] "
            f"from its streams: {sorted(by_name)!r}."
        )
    n_s = opts.model.n_sensors
    channels: list[Channel] = []
    arrays: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    report.rows = 0

    def load(name: str) -> tuple[np.ndarray, np.ndarray]:
        if name not in arrays:
            s = by_name[name]
            x = np.asarray(s["time_series"])
            if x.dtype.kind not in "fiu":
                raise ValueError(
                    f"{p.name}: stream {name!r} holds {x.dtype} values, not numbers."
                )
            x = x.astype(np.float64).reshape(len(x), -1)
            t = np.round(np.asarray(s["time_stamps"], np.float64) * 1e9).astype(
                np.int64
            )
            report.rows += len(t)
            t, keep = fix_times(
                t, report, where=f"{name} sample", max_jump_s=opts.max_jump_s
            )
            arrays[name] = (t[keep], x[keep])
        return arrays[name]

    for role, name in roles.items():
        if name not in by_name:
            report.warnings.append(f"no stream {name!r} ({role}) in the file: left out")
            continue
        t, x = load(name)
        channels.append(Channel(role, name, t, x, _layout(role, x.shape[1], n_s, name)))
    channels.append(jaw_channel(jaw_name, jaw_index, *load(jaw_name), p.name))
    return channels
