"""Files written exactly as other loggers write them, from a known motion.

``StudyMotion`` is a smooth, known session (12 IMU orientations, tool, wrist
and box poses, the jaw); the writers turn it into a study CSV log (byte for
byte as the study's ROS node ``save_to_file_all.py`` writes it, Python 2
number formatting included), a ROS 1 bag written with rosbags' own writer,
and an XDF file written per the format specification. Each returns what went
in, so a test compares an import with the truth. Not a test module.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from handtool.hand import default_hand_model
from handtool.preprocessing import JointAngles
from handtool.recording import euler_sequence

T0 = 1507123456.0  # ROS time of the first row, seconds (2017, Kinetic's time)


# ------------------------------------------------------------ tf, by hand
def tf_quaternion_matrix(q_xyzw: np.ndarray) -> np.ndarray:
    """tf.transformations.quaternion_matrix's rotation part, for (x, y, z, w)."""
    x, y, z, w = q_xyzw / np.linalg.norm(q_xyzw)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def tf_euler_from_quaternion_sxyz(q_xyzw: np.ndarray) -> tuple[float, float, float]:
    """tf's euler_from_quaternion(q) with its default axes 'sxyz', written out.

    tf's euler_from_matrix for firstaxis x, parity even, no repetition,
    static frame: i, j, k = 0, 1, 2 and
    ax = atan2(M[k, j], M[k, k]), ay = atan2(-M[k, i], cy), az = atan2(M[j, i], M[i, i])
    with cy = hypot(M[i, i], M[j, i]). Radians.
    """
    m = tf_quaternion_matrix(np.asarray(q_xyzw, float))
    cy = math.hypot(m[0, 0], m[1, 0])
    return (
        math.atan2(m[2, 1], m[2, 2]),
        math.atan2(-m[2, 0], cy),
        math.atan2(m[1, 0], m[0, 0]),
    )


def tf_sxyz_degrees(q_wxyz: np.ndarray) -> np.ndarray:
    """:func:`tf_euler_from_quaternion_sxyz` of many w-first quaternions, degrees."""
    q = np.asarray(q_wxyz, float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    m00, m10 = 1 - 2 * (y * y + z * z), 2 * (x * y + z * w)
    m20, m21, m22 = 2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)
    return np.degrees(
        np.stack(
            [
                np.arctan2(m21, m22),
                np.arctan2(-m20, np.hypot(m00, m10)),
                np.arctan2(m10, m00),
            ],
            axis=-1,
        )
    )


def elementary(axis: str, a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return {
        "x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
        "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
        "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
    }[axis]


def tf_euler_matrix(ai: float, aj: float, ak: float, axes: str) -> np.ndarray:
    """The rotation tf's euler_matrix(ai, aj, ak, axes) means, from its definition.

    Static ('s'): rotate ai about the first fixed axis, then aj about the
    second, then ak about the third: R = R3(ak) R2(aj) R1(ai). Rotating
    ('r'): about the moving axes, in the order named: R = R1(ai) R2(aj) R3(ak).
    """
    frame, (a1, a2, a3) = axes[0], axes[1:]
    if frame == "s":
        return elementary(a3, ak) @ elementary(a2, aj) @ elementary(a1, ai)
    return elementary(a1, ai) @ elementary(a2, aj) @ elementary(a3, ak)


# ------------------------------------------------------- Python 2 numbers
def py2_str(x: Any) -> str:
    """Python 2.7's str() of a number, as the node's '{0}'.format(x) writes it.

    Floats: 12 significant digits ('%.12g'), with '.0' added to a whole
    number; ints as they are.
    """
    if isinstance(x, int | np.integer):
        return str(int(x))
    x = float(x)
    if math.isnan(x):
        return "nan"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    s = f"{x:.12g}"
    if not any(c in s for c in ".e"):
        s += ".0"
    return s


# ------------------------------------------------------------ the motion
@dataclass
class StudyMotion:
    """A known session: smooth, slow motion, so interpolation error is small."""

    seed: int = 0
    model: Any = field(default_factory=default_hand_model)

    def __post_init__(self) -> None:
        rng = np.random.default_rng(self.seed)
        self._imu_amp = rng.uniform(0.15, 0.45, (12, 3))
        self._imu_phase = rng.uniform(0, 2 * np.pi, (12, 3))
        self._imu_freq = rng.uniform(0.15, 0.35, (12, 3))
        self._base = Rotation.from_rotvec(rng.normal(0, 0.3, (12, 3)))
        self._pose_phase = rng.uniform(0, 2 * np.pi, (3, 6))

    def imu(self, t: np.ndarray) -> np.ndarray:
        """w-first quaternions (n, 12, 4), in the hand model's sensor order."""
        t = np.asarray(t, float)
        rv = self._imu_amp * np.sin(
            2 * np.pi * self._imu_freq * t[:, None, None] + self._imu_phase
        )
        out = np.empty((len(t), 12, 4))
        for k in range(12):
            r = Rotation.from_rotvec(rv[:, k]) * self._base[k]
            out[:, k] = r.as_quat(scalar_first=True)
        return out

    def joints(self, t: np.ndarray) -> np.ndarray:
        """The 15 joint angles handtool computes from :meth:`imu`, degrees."""
        q = self.imu(t).reshape(len(t), 48)
        return JointAngles(hand_model=self.model).fit_transform(q)

    def pose(self, which: int, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(w-first quaternion (n, 4), position in metres (n, 3)) of tool 0/1/2."""
        t = np.asarray(t, float)
        ph = self._pose_phase[which]
        rv = np.stack(
            [0.5 * np.sin(2 * np.pi * 0.2 * t + ph[i]) for i in range(3)], axis=1
        )
        base = Rotation.from_euler("xyz", [10 * which, -20, 30 + which], degrees=True)
        q = (Rotation.from_rotvec(rv) * base).as_quat(scalar_first=True)
        pos = np.stack(
            [
                0.1 * which - 0.05 + 0.04 * np.sin(2 * np.pi * 0.25 * t + ph[3 + i])
                for i in range(3)
            ],
            axis=1,
        ) + np.array([0.0, 0.1, -1.2])
        return q, pos

    def jaw(self, t: np.ndarray) -> np.ndarray:
        return 15.0 + 12.0 * np.sin(2 * np.pi * 0.3 * np.asarray(t, float))

    def targets(self, t: np.ndarray) -> np.ndarray:
        """roll, pitch, yaw of the tool relative to the wrist (handtool's), and jaw."""
        qt, _ = self.pose(0, t)
        qw, _ = self.pose(1, t)
        rel = Rotation.from_quat(qw, scalar_first=True).inv() * Rotation.from_quat(
            qt, scalar_first=True
        )
        return np.column_stack([rel.as_euler("xyz", degrees=True), self.jaw(t)])


@dataclass
class Plan:
    """When each device sends, and what goes wrong (seconds from the start)."""

    duration: float = 8.0
    glove_start: float = 0.3
    tracker_start: float = 0.6
    lost: tuple[float, float] = (3.0, 3.6)  # the tool marker hidden
    imu_rate: float = 100.0
    ndi_rate: float = 60.0
    log_rate: float = 50.0


def _latest(t_send: np.ndarray, t_row: np.ndarray) -> np.ndarray:
    """Index of the last message sent at or before each row; -1 for none yet."""
    return np.searchsorted(t_send, t_row, side="right") - 1


# ------------------------------------------------------------ study CSV
HEADER = (
    "seconds,"
    "ffj1,ffj2, ffj3, ffj4, mfj1, mfj2, mfj3, mfj4, thj1, thj2,"
    "thj3, thj4, thj5, wrj1, wrj2, Tool,"
    "," + "".join(f"S{k}.x,S{k}.y,S{k}.z," for k in range(12)) + ","
    "tool_pose.position.x,tool_pose.position.y,tool_pose.position.z,"
    "tool_pose.orientation.x,tool_pose.orientation.y,tool_pose.orientation.z,"
    "wrist_pose.position.x,wrist_pose.position.y,wrist_pose.position.z,"
    "wrist_pose.orientation.x,wrist_pose.orientation.y,wrist_pose.orientation.z,"
    "box_pose.position.x,box_pose.position.y,box_pose.position.z,"
    "box_pose.orientation.x,box_pose.orientation.y,box_pose.orientation.z, \r\n"
)


def study_row(seconds: float, joints16: list, imu36: list, poses18: list) -> str:
    """One row as the node's format string writes it (each field then a comma)."""
    return (
        py2_str(seconds)
        + ","
        + "".join(py2_str(v) + "," for v in joints16)
        + ","
        + "".join(py2_str(v) + "," for v in imu36)
        + ","
        + "".join(py2_str(v) + "," for v in poses18)
        + "\r\n"
    )


def write_study_csv(
    path: Path,
    motion: StudyMotion,
    plan: Plan,
    *,
    restart_at: float | None = None,
    step_back_at: float | None = None,
    euler_axes: str = "sxyz",
    imu_perm: list[int] | None = None,
    tool_scale: float = 1.0,
    position_scale: float = 1.0,
) -> dict[str, Any]:
    """Write a study CSV log of ``motion``; returns the rows' facts.

    ``restart_at``: a second header there (the node restarted into the same
    file); ``step_back_at``: the ROS clock steps back 5 s there (and stays);
    ``euler_axes``: the convention of the angles written; ``imu_perm``: the
    model's sensor index written as S0, S1...; ``tool_scale``: the Tool column
    in units of 1/scale degree (raw counts); ``position_scale``: positions in
    m / scale.
    """
    rng = np.random.default_rng(motion.seed + 1)
    n = int(plan.duration * plan.log_rate)
    t_row = np.arange(n) / plan.log_rate + rng.uniform(0, 0.002, n)
    t_imu = np.arange(plan.glove_start, plan.duration, 1 / plan.imu_rate)
    t_ndi = np.arange(plan.tracker_start, plan.duration, 1 / plan.ndi_rate)
    lost = (t_ndi >= plan.lost[0]) & (t_ndi < plan.lost[1])
    t_tool = t_ndi[~lost]
    imu_q = motion.imu(t_imu)
    if euler_axes == "sxyz":
        euler = tf_sxyz_degrees(imu_q)
    else:
        seq = euler_sequence(euler_axes)
        euler = (
            Rotation.from_quat(imu_q.reshape(-1, 4), scalar_first=True)
            .as_euler(seq, degrees=True)
            .reshape((*imu_q.shape[:-1], 3))
        )
    euler = euler[:, list(imu_perm)] if imu_perm is not None else euler
    joints = np.column_stack([motion.joints(t_imu), tool_scale * motion.jaw(t_imu)])
    poses = {}
    for which, ts in ((0, t_tool), (1, t_ndi), (2, t_ndi)):
        q, p = motion.pose(which, ts)
        if euler_axes == "sxyz":
            e = tf_sxyz_degrees(q)
        else:
            e = Rotation.from_quat(q, scalar_first=True).as_euler(seq, degrees=True)
        poses[which] = (ts, np.column_stack([p * position_scale, e]))
    i_imu = _latest(t_imu, t_row)
    lines = [HEADER]
    for r in range(n):
        if restart_at is not None and abs(t_row[r] - restart_at) < 0.5 / plan.log_rate:
            lines.append(HEADER)
        k = i_imu[r]
        j16 = [0] * 16 if k < 0 else list(joints[k])
        imu36 = [0] * 36 if k < 0 else list(euler[k].reshape(-1))
        p18: list = []
        for which in (0, 1, 2):
            ts, v = poses[which]
            m = _latest(ts, t_row[r : r + 1])[0]
            p18 += [0.0] * 6 if m < 0 else list(v[m])
        clock = T0 + t_row[r]
        if step_back_at is not None and t_row[r] >= step_back_at:
            clock -= 5.0
        lines.append(study_row(clock, j16, imu36, p18))
    path.write_bytes("".join(lines).encode())
    return {
        "t_row": t_row,
        "rows_before_glove": int((i_imu < 0).sum()),
        "rows_before_tracker": int((_latest(t_ndi, t_row) < 0).sum()),
        "rows_lost": int(((t_row >= plan.lost[0]) & (t_row < plan.lost[1])).sum()),
    }


# ------------------------------------------------------------ ROS 1 bag
FLOAT64_ARRAY_STAMPED = "Header header\nfloat64[] data\n"
FLOAT64_ARRAY_STAMPED_TYPE = "hand_tracking/msg/Float64ArrayStamped"


def write_study_bag(path: Path, motion: StudyMotion, plan: Plan) -> dict[str, Any]:
    """A ROS 1 bag of the study's topics, written with rosbags' own writer."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(
        get_types_from_msg(FLOAT64_ARRAY_STAMPED, FLOAT64_ARRAY_STAMPED_TYPE)
    )
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    Pose = store.types["geometry_msgs/msg/Pose"]
    Point = store.types["geometry_msgs/msg/Point"]
    Quat = store.types["geometry_msgs/msg/Quaternion"]
    PoseArray = store.types["geometry_msgs/msg/PoseArray"]
    PoseStamped = store.types["geometry_msgs/msg/PoseStamped"]
    ArrayStamped = store.types[FLOAT64_ARRAY_STAMPED_TYPE]
    Float64 = store.types["std_msgs/msg/Float64"]

    def header(t: float, seq: int) -> Any:
        ns = round((T0 + t) * 1e9)
        return Header(
            seq=seq, stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="world"
        )

    t_imu = np.arange(plan.glove_start, plan.duration, 1 / plan.imu_rate)
    t_ndi = np.arange(plan.tracker_start, plan.duration, 1 / plan.ndi_rate)
    lost = (t_ndi >= plan.lost[0]) & (t_ndi < plan.lost[1])
    imu_q = motion.imu(t_imu)
    joints = np.column_stack([motion.joints(t_imu), motion.jaw(t_imu)])
    messages: list[tuple[int, str, Any, str]] = []
    for i, t in enumerate(t_imu):
        poses = []
        for k in range(13):  # 12 sensors and the board's own, as the node sends
            w, x, y, z = imu_q[i, min(k, 11)]
            e = tf_euler_from_quaternion_sxyz([x, y, z, w])
            poses.append(
                Pose(
                    position=Point(x=e[0], y=e[1], z=e[2]),
                    orientation=Quat(x=x, y=y, z=z, w=w),
                )
            )
        msg = PoseArray(header=header(t, i), poses=poses)
        messages.append((t, "/imu_pub_array", msg, "geometry_msgs/msg/PoseArray"))
        arr = ArrayStamped(header=header(t, i), data=joints[i].astype(np.float64))
        messages.append(
            (t + 0.0004, "/hand_joints_array", arr, FLOAT64_ARRAY_STAMPED_TYPE)
        )
        # the jaw alone, too, as a message without a header
        jaw = Float64(data=float(joints[i, 15]))
        messages.append((t, "/jaw", jaw, "std_msgs/msg/Float64"))
    # the NDI driver: one message per tool and frame: zeros until it first sees
    # the markers, then the tool's pose while it is seen (and, while lost, its
    # last pose again: the stale value a logger keeps)
    t_early = np.arange(plan.glove_start, plan.tracker_start, 1 / plan.ndi_rate)
    for which, name in ((0, "Tool"), (1, "Wrist"), (2, "Box")):
        q, p = motion.pose(which, t_ndi)
        q = np.concatenate([np.zeros((len(t_early), 4)), q])
        p = np.concatenate([np.zeros((len(t_early), 3)), p])
        last = None
        lost_all = np.concatenate([np.zeros(len(t_early), bool), lost])
        for i, t in enumerate(np.concatenate([t_early, t_ndi])):
            if which == 0 and lost_all[i]:
                if last is None:
                    continue
                qq, pp = last
            else:
                qq, pp = q[i], p[i]
                last = (qq, pp)
            msg = PoseStamped(
                header=header(t, i),
                pose=Pose(
                    position=Point(x=pp[0], y=pp[1], z=pp[2]),
                    orientation=Quat(x=qq[1], y=qq[2], z=qq[3], w=qq[0]),
                ),
            )
            topic = f"/ndi/{name}/position_cartesian_current"
            messages.append(
                (t + 0.0002 * which, topic, msg, "geometry_msgs/msg/PoseStamped")
            )
    messages.sort(key=lambda m: m[0])
    with Writer(path) as writer:
        conns: dict[str, Any] = {}
        for t, topic, msg, msgtype in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(
                conns[topic],
                round((T0 + t + 0.001) * 1e9),
                store.serialize_ros1(msg, msgtype),
            )
    return {"n_lost": int(lost.sum()), "n_early": len(t_early)}


# ------------------------------------------------------------------ XDF
def _varlen(n: int) -> bytes:
    if n < 256:
        return bytes([1]) + struct.pack("<B", n)
    if n < 2**32:
        return bytes([4]) + struct.pack("<I", n)
    return bytes([8]) + struct.pack("<Q", n)


def _chunk(tag: int, content: bytes) -> bytes:
    body = struct.pack("<H", tag) + content
    return _varlen(len(body)) + body


def write_xdf(path: Path, streams: list[dict[str, Any]]) -> None:
    """An XDF 1.0 file per the specification: header, stream headers, samples, footers.

    Each stream: ``name``, ``type``, ``t`` (seconds), ``x`` (n, channels)
    float64, optional ``labels``; samples in chunks of up to 50, every
    sample with its time stamp, and one clock offset of zero per stream.
    """
    out = bytearray(b"XDF:")
    out += _chunk(1, b'<?xml version="1.0"?><info><version>1.0</version></info>')
    for sid, s in enumerate(streams, start=1):
        x = np.asarray(s["x"], dtype=np.float64)
        chans = "".join(
            f"<channel><label>{lab}</label></channel>" for lab in s.get("labels", [])
        )
        xml = (
            '<?xml version="1.0"?><info>'
            f"<name>{s['name']}</name><type>{s.get('type', '')}</type>"
            f"<channel_count>{x.shape[1]}</channel_count>"
            f"<nominal_srate>{s.get('srate', 0)}</nominal_srate>"
            "<channel_format>double64</channel_format>"
            f"<source_id>handtool-test-{sid}</source_id>"
            f"<desc><channels>{chans}</channels></desc></info>"
        ).encode()
        out += _chunk(2, struct.pack("<I", sid) + xml)
    for sid, s in enumerate(streams, start=1):
        x = np.asarray(s["x"], dtype=np.float64)
        t = np.asarray(s["t"], dtype=np.float64)
        for a in range(0, len(t), 50):
            body = bytearray(struct.pack("<I", sid))
            body += _varlen(len(t[a : a + 50]))
            for i in range(a, min(a + 50, len(t))):
                body += bytes([8]) + struct.pack("<d", t[i])
                body += x[i].astype("<f8").tobytes()
            out += _chunk(3, bytes(body))
        out += _chunk(4, struct.pack("<I", sid) + struct.pack("<dd", t[-1], 0.0))
    for sid, s in enumerate(streams, start=1):
        t = np.asarray(s["t"], dtype=np.float64)
        xml = (
            '<?xml version="1.0"?><info>'
            f"<first_timestamp>{t[0]}</first_timestamp>"
            f"<last_timestamp>{t[-1]}</last_timestamp>"
            f"<sample_count>{len(t)}</sample_count></info>"
        ).encode()
        out += _chunk(6, struct.pack("<I", sid) + xml)
    path.write_bytes(bytes(out))


def write_study_xdf(path: Path, motion: StudyMotion, plan: Plan) -> dict[str, Any]:
    """An XDF file with streams equivalent to the study's topics."""
    t_imu = np.arange(plan.glove_start, plan.duration, 1 / plan.imu_rate)
    t_ndi = np.arange(plan.tracker_start, plan.duration, 1 / plan.ndi_rate)
    lost = (t_ndi >= plan.lost[0]) & (t_ndi < plan.lost[1])
    q = motion.imu(t_imu)
    imu = np.concatenate([q[..., 1:], q[..., :1]], axis=-1).reshape(len(t_imu), 48)
    joints = np.column_stack([motion.joints(t_imu), motion.jaw(t_imu)])
    streams = [
        {
            "name": "imu_pub_array",
            "type": "Orientation",
            "t": T0 + t_imu,
            "x": imu,
            "srate": 100,
        },
        {
            "name": "hand_joints_array",
            "type": "Joints",
            "t": T0 + t_imu,
            "x": joints,
            "srate": 100,
        },
    ]
    # zeros until the tracker sees the markers; the tool's last pose repeated
    # while it is lost (a bridge that keeps sending what it last had)
    t_early = np.arange(plan.glove_start, plan.tracker_start, 1 / plan.ndi_rate)
    for which, name in ((0, "Tool"), (1, "Wrist"), (2, "Box")):
        qq, p = motion.pose(which, t_ndi)
        x = np.column_stack([p, qq[:, 1:], qq[:, :1]])
        if which == 0:
            first = np.flatnonzero(lost)[0]
            x[lost] = x[first - 1]
        x = np.concatenate([np.zeros((len(t_early), 7)), x])
        ts = np.concatenate([t_early, t_ndi])
        streams.append(
            {"name": name, "type": "Pose", "t": T0 + ts, "x": x, "srate": 60}
        )
    write_xdf(path, streams)
    return {"n_lost": int(lost.sum()), "n_early": len(t_early)}
