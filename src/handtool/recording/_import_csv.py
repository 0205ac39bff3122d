"""The study's CSV logs (its ROS node ``save_to_file_all.py``) as logged channels.

The node appends one row every 20 ms (``rospy.Rate(50)``) with the last
value received on each topic: ``seconds`` (ROS time), the 16 values of
``/hand_joints_array`` (15 joint angles and ``Tool``, the jaw), an empty
field, three values per IMU (``S0.x`` ... ``S11.z``), an empty field, and
the tool, wrist and box poses (``<name>_pose.position.x`` ...
``<name>_pose.orientation.z``), each field followed by a comma; lines end in
CRLF, and the header ends ``, `` instead. The file is opened in append mode,
so a node restarted within the same minute writes a second header into the
same file. Numbers are Python 2 ``str()`` of floats (12 significant digits:
ROS times keep 10 ms), and ``0`` for values never received.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ._import_mapping import Channel, ImportOptions, parse_channel_spec
from ._import_quality import ImportReport, fix_times

__all__ = ["STUDY_JOINT_COLUMNS", "read_study_csv"]

#: The joint columns of the study's header, in the hand model's joint order.
STUDY_JOINT_COLUMNS = [
    "ffj1",
    "ffj2",
    "ffj3",
    "ffj4",
    "mfj1",
    "mfj2",
    "mfj3",
    "mfj4",
    "thj1",
    "thj2",
    "thj3",
    "thj4",
    "thj5",
    "wrj1",
    "wrj2",
]
DEFAULT_NAMES = {
    "imu": "S",
    "tool": "tool_pose",
    "wrist": "wrist_pose",
    "box": "box_pose",
}
DEFAULT_JAW = "Tool"
_AXES = ("x", "y", "z")


def _ns(text: str) -> int:
    """Seconds as written (``1507123456.79``) -> exact integer nanoseconds."""
    t = text.strip()
    whole, dot, frac = t.partition(".")
    if (
        "e" in t.lower()
        or not whole.lstrip("-").isdigit()
        or not (frac.isdigit() or not dot)
    ):
        return round(float(t) * 1e9)
    sign = -1 if whole.startswith("-") else 1
    return sign * (
        abs(int(whole)) * 1_000_000_000 + int((frac or "0").ljust(9, "0")[:9])
    )


def _header(line: str) -> list[str]:
    return [f.strip() for f in line.split(",")]


def _columns(
    header: list[str], opts: ImportOptions, report: ImportReport, path: Path
) -> dict[str, tuple[list[int], str]]:
    """Role -> (column indices, layout)."""
    where = {name: i for i, name in enumerate(header) if name}
    out: dict[str, tuple[list[int], str]] = {}

    def need(names: list[str], role: str) -> list[int] | None:
        missing = [n for n in names if n not in where]
        if missing:
            report.warnings.append(
                f"no {role} columns {missing[:3]!r}{'...' if len(missing) > 3 else ''} "
                "in the header: left out"
            )
            return None
        return [where[n] for n in names]

    prefix = opts.name_of("imu", DEFAULT_NAMES["imu"])
    if prefix:
        n_s = opts.model.n_sensors
        idx = need([f"{prefix}{k}.{a}" for k in range(n_s) for a in _AXES], "imu")
        if idx:
            out["imu"] = (idx, "euler")
    joints = opts.name_of("joints", "study")
    if joints:
        idx = need(list(STUDY_JOINT_COLUMNS), "joint")
        if idx:
            out["joints"] = (idx, "array")
    for role, prefix in opts.tools(
        {k: v for k, v in DEFAULT_NAMES.items() if k != "imu"}
    ).items():
        names = [f"{prefix}.position.{a}" for a in _AXES] + [
            f"{prefix}.orientation.{a}" for a in _AXES
        ]
        if f"{prefix}.orientation.w" in where:
            idx = need([*names, f"{prefix}.orientation.w"], role)
            layout = "quaternion-xyzw"
        else:
            idx = need(names, role)
            layout = opts.pose_orientation
        if idx:
            out[role] = (idx, layout)
    jaw_spec = opts.jaw_channel or DEFAULT_JAW
    jaw, index = parse_channel_spec(jaw_spec)
    if index is not None or jaw not in where:
        raise ValueError(
            f"{path.name}: the jaw column {jaw_spec!r} is not in its header; give "
            f"--jaw-channel one of its columns: {[h for h in header if h][:20]!r}..."
        )
    out["jaw"] = ([where[jaw]], "scalar")
    return out


def _numbers(
    rows: list[list[str]], used: list[int], width: int
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.bool_]]:
    """Times (exact ns), the used columns as floats, and which rows parsed."""
    n = len(rows)
    t = np.zeros(n, dtype=np.int64)
    values = np.full((n, width), np.nan)
    ok = np.ones(n, dtype=bool)
    try:  # numpy's C parser, for the common case of a clean file
        if n:
            block = np.loadtxt(
                io.StringIO("\n".join(",".join(r) for r in rows)),
                delimiter=",",
                usecols=used,
                ndmin=2,
                dtype=np.float64,
            )
            values[:, used] = block
        t[:] = [_ns(r[0]) for r in rows]
        return t, values, ok
    except ValueError:
        pass
    for r, fields in enumerate(rows):  # row by row, to find the bad ones
        try:
            t[r] = _ns(fields[0])
            for i in used:
                values[r, i] = float(fields[i])
        except ValueError:
            ok[r] = False
    return t, values, ok


def read_study_csv(
    path: str | Path, opts: ImportOptions, report: ImportReport
) -> list[Channel]:
    """Logged channels of one study CSV log.

    Parameters
    ----------
    path : str or Path
    opts : ImportOptions
    report : ImportReport
        Filled in: rows, malformed rows, restarts, clock events.

    Returns
    -------
    channels : list of Channel
    """
    p = Path(path)
    with open(p, encoding="utf-8", errors="replace", newline="") as f:
        text = f.read()
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    header: list[str] | None = None
    rows: list[list[str]] = []
    report.time.setdefault("restarts", 0)
    decimals = 0
    for k, raw in enumerate(lines):
        line = raw.rstrip("\r")
        if line.startswith("seconds,"):
            fields = _header(line)
            if header is None:
                header = fields
            elif fields != header:
                raise ValueError(
                    f"{p.name} line {k + 1}: a second header, with other columns than "
                    "the first; split the file where the logger restarted."
                )
            else:
                report.time["restarts"] += 1
                report.events.append(
                    f"line {k + 1}: a second header (the logger restarted into this file)"
                )
            continue
        if header is None:
            raise ValueError(
                f"{p.name}: line {k + 1} comes before any header; a study log starts "
                "with 'seconds,ffj1,...' (use --format for another layout)."
            )
        fields = line.split(",")
        if len(fields) != len(header):
            if k == len(lines) - 1 and not text.endswith("\n"):
                report.events.append(f"line {k + 1}: cut short (the last line)")
            report.malformed += 1
            continue
        rows.append(fields)
        frac = fields[0].partition(".")[2]
        decimals = max(decimals, len(frac))
    if header is None:
        raise ValueError(f"{p.name}: empty, or no 'seconds,...' header.")
    report.rows = len(rows) + report.malformed
    cols = _columns(header, opts, report, p)
    used = sorted({i for idx, _ in cols.values() for i in idx})
    t, values, ok = _numbers(rows, used, len(header))
    report.malformed += int((~ok).sum())
    t, values = t[ok], values[ok]
    report.notes["time_resolution_s"] = 10.0**-decimals if decimals else 1.0
    t, keep = fix_times(t, report, where="row", max_jump_s=opts.max_jump_s)
    t, values = t[keep], values[keep]
    out: list[Channel] = []
    jaw_col = cols["jaw"][0][0]
    if "joints" in cols and header[jaw_col] == DEFAULT_JAW:
        # The study's jaw is the 16th value of /hand_joints_array: a row of
        # the array is new when any of its 16 values is, and the jaw is a
        # measurement where its array's row is one.
        cols["joints"] = ([*cols["joints"][0], jaw_col], "array")
    for role, (idx, layout) in cols.items():
        v: NDArray[np.float64] = values[:, idx]
        if role == "jaw" and "joints" in cols and jaw_col in cols["joints"][0]:
            whole = values[:, cols["joints"][0]]
            index = cols["joints"][0].index(jaw_col)
            out.append(Channel(role, header[jaw_col], t, whole, "array", index=index))
            continue
        source = header[idx[0]].rsplit(".", 2)[0] if role != "jaw" else header[idx[0]]
        out.append(Channel(role, source, t, v, layout))
    return out
