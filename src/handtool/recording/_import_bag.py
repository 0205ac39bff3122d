"""ROS 1 bags as logged channels, read with rosbags.

The study's topics: ``/imu_pub_array`` (``geometry_msgs/PoseArray``: each
IMU's quaternion in ``orientation``; its node also puts the Euler angles in
``position``, which is ignored here), ``/hand_joints_array`` (the study's
own ``Float64ArrayStamped``: a header and ``float64[] data``, the 15 joint
angles and the jaw) and ``/ndi/<Tool|Wrist|Box>/position_cartesian_current``
(``geometry_msgs/PoseStamped``). Every message type, the custom ones
included, is decoded from the definitions the bag carries, so no ROS
installation and no copy of the study's message package is needed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ._import_mapping import Channel, ImportOptions, jaw_channel, parse_channel_spec
from ._import_quality import ImportReport, fix_times

__all__ = ["DEFAULT_TOPICS", "read_ros1_bag"]

DEFAULT_TOPICS = {
    "imu": "/imu_pub_array",
    "joints": "/hand_joints_array",
    "tool": "/ndi/Tool/position_cartesian_current",
    "wrist": "/ndi/Wrist/position_cartesian_current",
    "box": "/ndi/Box/position_cartesian_current",
}
DEFAULT_JAW = "/hand_joints_array[15]"


def _stamp_ns(msg: Any) -> int:
    header = getattr(msg, "header", None)
    stamp = getattr(header, "stamp", None)
    if stamp is None:
        return 0
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _pose_values(pose: Any) -> list[float]:
    """position then (x, y, z, w) of a Pose or a Transform."""
    p: Any = getattr(pose, "position", None) or getattr(pose, "translation", None)
    q: Any = getattr(pose, "orientation", None) or getattr(pose, "rotation", None)
    return [p.x, p.y, p.z, q.x, q.y, q.z, q.w]


def _decode(msg: Any, role: str, n_sensors: int, topic: str) -> tuple[list[float], str]:
    """One message's values, and their layout."""
    if role == "imu" and hasattr(msg, "poses"):
        poses = msg.poses
        if len(poses) < n_sensors:
            raise ValueError(
                f"{topic}: a PoseArray of {len(poses)} poses; the glove has "
                f"{n_sensors} IMUs."
            )
        out: list[float] = []
        for pose in poses[:n_sensors]:
            q = pose.orientation
            out += [q.x, q.y, q.z, q.w]
        return out, "quaternion-xyzw"
    for attr in ("pose", "transform"):
        inner = getattr(msg, attr, None)
        if inner is not None and not hasattr(inner, "covariance"):
            return _pose_values(inner), "quaternion-xyzw"
        if inner is not None:  # PoseWithCovarianceStamped
            return _pose_values(inner.pose), "quaternion-xyzw"
    if hasattr(msg, "position") and hasattr(msg, "orientation"):
        return _pose_values(msg), "quaternion-xyzw"
    data = getattr(msg, "data", None)
    if data is not None:
        arr = np.atleast_1d(np.asarray(data, dtype=np.float64))
        return arr.tolist(), "array"
    raise ValueError(
        f"{topic}: cannot read a {type(msg).__name__} as {role!r}; handtool reads "
        "PoseArray (imu), PoseStamped/Pose/TransformStamped (tools) and messages "
        "with a 'data' field (joints, jaw)."
    )


def read_ros1_bag(
    path: str | Path, opts: ImportOptions, report: ImportReport
) -> list[Channel]:
    """Logged channels of the study's topics (or those named) in one ROS 1 bag.

    Times are the messages' header stamps where every message of a topic
    has one, else the times the bag recorded them at (noted per topic in
    ``report.notes["time_base"]``).
    """
    try:
        from rosbags.highlevel import AnyReader
    except ImportError as err:
        raise ImportError(
            "reading ROS 1 bags needs rosbags: pip install 'handtool[import]'."
        ) from err

    p = Path(path)
    roles = opts.roles(DEFAULT_TOPICS)
    jaw_topic, jaw_index = parse_channel_spec(opts.jaw_channel or DEFAULT_JAW)
    wanted = {v: k for k, v in roles.items()}
    n_s = opts.model.n_sensors
    rows: dict[str, tuple[list[int], list[int], list[list[float]]]] = {}
    layouts: dict[str, str] = {}
    with AnyReader([p]) as reader:
        topics = {c.topic for c in reader.connections}
        for role, topic in roles.items():
            if topic not in topics:
                report.warnings.append(
                    f"no topic {topic!r} ({role}) in the bag: left out"
                )
        if jaw_topic not in topics:
            raise ValueError(
                f"{p.name}: no jaw topic {jaw_topic!r}; give --jaw-channel TOPIC[INDEX] "
                f"from its topics: {sorted(topics)!r}."
            )
        read = {*wanted, jaw_topic}
        conns = [c for c in reader.connections if c.topic in read]
        for conn, log_ns, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            topic = conn.topic
            role = wanted.get(topic, "jaw")
            values, layout = _decode(msg, role, n_s, topic)
            layouts[topic] = layout
            stamps, logs, vals = rows.setdefault(topic, ([], [], []))
            stamps.append(_stamp_ns(msg))
            logs.append(int(log_ns))
            vals.append(values)
    report.rows = sum(len(v[0]) for v in rows.values())
    report.notes["time_base"] = {}
    channels: list[Channel] = []
    arrays = {}
    for topic, (stamps, logs, vals) in rows.items():
        st = np.asarray(stamps, dtype=np.int64)
        use_stamps = bool(len(st)) and bool((st > 0).all())
        t = st if use_stamps else np.asarray(logs, dtype=np.int64)
        report.notes["time_base"][topic] = "header stamp" if use_stamps else "bag time"
        widths = {len(v) for v in vals}
        if len(widths) != 1:
            raise ValueError(
                f"{p.name}: {topic} messages have {sorted(widths)} values; handtool "
                "needs the same number in every message."
            )
        v = np.asarray(vals, dtype=np.float64)
        t, keep = fix_times(
            t, report, where=f"{topic} message", max_jump_s=opts.max_jump_s
        )
        arrays[topic] = (t[keep], v[keep])
    for topic, role in wanted.items():
        if topic in arrays:
            t, v = arrays[topic]
            channels.append(Channel(role, topic, t, v, layouts[topic]))
    channels.append(jaw_channel(jaw_topic, jaw_index, *arrays[jaw_topic], p.name))
    return channels
