"""From another logger's channels to handtool's streams: names, conventions, units.

Every importer (study CSV, ROS 1 bag, XDF) reads its file into
:class:`Channel` objects, the values exactly as logged; this module finds
the measurements among them (:mod:`._import_quality`), converts
orientations and units, and builds the ``imu``, ``hx711`` and ``polaris``
streams every handtool tool reads, plus a ``joint_angles`` stream with the
joint angles the logger computed itself.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._checks import check_number
from .._quaternion import qfrom_euler
from ..hand import HandModel, default_hand_model
from ..timeseries import Stream
from ._import_quality import ChannelQuality, ImportReport, sample_mask

__all__ = [
    "Channel",
    "ImportOptions",
    "build_streams",
    "euler_sequence",
    "logged_euler_to_quaternion",
]

#: Roles every importer knows; any other role name is a tracked tool.
GLOVE_ROLES = ("imu", "joints")
POSITION_UNITS = {"m": 1000.0, "cm": 10.0, "mm": 1.0}
ANGLE_UNITS = ("deg", "rad")
POSE_ORIENTATIONS = ("euler", "quaternion-xyz")
#: Jaw values in degrees are kept as HX711 "counts" of a thousandth of a degree.
MILLIDEGREES = 1000.0
_AXES = set("xyz")


def euler_sequence(convention: str) -> str:
    """The scipy Euler sequence for a tf axes name or a scipy sequence.

    tf (``tf.transformations``, after Gohlke's ``transformations.py``)
    names a convention by its frame and axes: ``"s"`` (static, extrinsic)
    or ``"r"`` (rotating, intrinsic) and the axes in the order the rotations
    are applied, the angles ``(ai, aj, ak)`` in that order. Its default,
    ``"sxyz"``, is a rotation ``ai`` about the fixed x axis, then ``aj``
    about the fixed y, then ``ak`` about the fixed z: ``R = Rz(ak) Ry(aj)
    Rx(ai)``, which is scipy's lowercase (extrinsic) ``"xyz"`` with the
    angles in the same order, and the same rotation as scipy's intrinsic
    ``"ZYX"`` with the angles reversed. ``"r" + axes`` is scipy's uppercase
    (intrinsic) sequence with the angles in the same order.

    Parameters
    ----------
    convention : str
        A tf name (``"sxyz"``, ``"rzyx"``, ``"szxz"``...) or a scipy
        sequence (``"xyz"`` extrinsic, ``"ZYX"`` intrinsic).

    Returns
    -------
    seq : str

    Examples
    --------
    >>> euler_sequence("sxyz"), euler_sequence("rzyx"), euler_sequence("ZYX")
    ('xyz', 'ZYX', 'ZYX')
    """
    text = str(convention).strip()
    frame, axes = (text[0], text[1:]) if len(text) == 4 else ("", text)
    ok = (
        len(axes) == 3
        and set(axes.lower()) <= _AXES
        and axes.lower()[0] != axes.lower()[1] != axes.lower()[2]
        and (axes.islower() or axes.isupper())
        and (frame in ("s", "r") if frame else True)
        and (axes.islower() if frame else True)
    )
    if not ok:
        raise ValueError(
            f"Euler convention {convention!r} is neither a tf axes name (s or r, then "
            "three axes with no two neighbours alike: 'sxyz', the default of tf's "
            "euler_from_quaternion, 'rzyx', 'szxz'...) nor a scipy sequence ('xyz' "
            "extrinsic, 'ZYX' intrinsic)."
        )
    if frame == "r":
        return axes.upper()
    return axes


def logged_euler_to_quaternion(
    angles: NDArray[np.float64], convention: str = "sxyz", *, unit: str = "deg"
) -> NDArray[np.float64]:
    """Unit quaternions, w first, from logged Euler angles: ``(..., 3) -> (..., 4)``.

    Examples
    --------
    A quarter turn about z in tf's default ``sxyz`` (roll, pitch, yaw):

    >>> logged_euler_to_quaternion(np.array([0.0, 0.0, 90.0])).round(6)
    array([0.707107, 0.      , 0.      , 0.707107])
    """
    if unit not in ANGLE_UNITS:
        raise ValueError(f"angle unit {unit!r} is not one of {ANGLE_UNITS!r}.")
    a = np.asarray(angles, dtype=np.float64)
    flat = a.reshape(-1, 3)
    out = np.full((len(flat), 4), np.nan)
    ok = np.isfinite(flat).all(axis=1)
    if ok.any():
        rad = np.radians(flat[ok]) if unit == "deg" else flat[ok]
        out[ok] = qfrom_euler(euler_sequence(convention), rad)
    return out.reshape(*a.shape[:-1], 4)


def _xyzw_to_wxyz(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """w-first quaternions from (x, y, z, w); zero or non-finite ones are NaN."""
    q = np.asarray(q, dtype=np.float64)
    out = np.concatenate([q[..., 3:4], q[..., :3]], axis=-1)
    norm = np.linalg.norm(out, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = out / norm
    out[~np.isfinite(out).all(axis=-1) | (norm[..., 0] == 0)] = np.nan
    return out


@dataclass(eq=False)
class Channel:
    """One logged channel: its rows' times and values, exactly as logged.

    Attributes
    ----------
    role : str
        ``"imu"``, ``"joints"``, ``"jaw"`` or a tool name.
    source : str
        Where in the file it came from (topic, stream, column prefix).
    t_ns : ndarray of int64, shape (n,)
        Monotonic times, nanoseconds (see :func:`._import_quality.fix_times`).
    values : ndarray of float64, shape (n, k)
    layout : str
        What the values are: ``"euler"`` (imu: 3 angles per sensor; pose:
        position then 3 angles), ``"quaternion-xyzw"`` (imu: x, y, z, w per
        sensor; pose: position then x, y, z, w), ``"quaternion-xyz"`` (pose:
        position then the quaternion's x, y, z, w >= 0 left out),
        ``"scalar"``, ``"array"``.
    index : int, optional
        The jaw's value within each row, when the row is an array.
    """

    role: str
    source: str
    t_ns: NDArray[np.int64]
    values: NDArray[np.float64]
    layout: str = "array"
    index: int | None = None


@dataclass(kw_only=True)
class ImportOptions:
    """How another logger's names and conventions map to handtool's.

    Parameters
    ----------
    names : mapping of str to str, optional
        Role -> the file's name for it: ``"imu"``, ``"joints"`` and each
        tool (``"tool"``, ``"wrist"``, ``"box"``, or any other name: it
        becomes a Polaris tool of that name). A CSV column prefix, a bag
        topic or an XDF stream name; an empty name leaves the role out.
        Unnamed roles take the format's defaults (the study's names).
    imu_order : sequence of str, optional
        The hand model's sensor name of each logged IMU, in the file's order
        (S0, S1, ...); by default the model's own order (the study's glove).
    jaw_channel : str, optional
        Where the jaw is: a CSV column, ``TOPIC[INDEX]`` in a bag (a
        ``std_msgs/Float64`` topic without the index), ``STREAM[CHANNEL]``
        in an XDF file. By default the study's: the 16th value of the hand
        joints (the ``Tool`` column).
    jaw_calibration : JawCalibration or dict, optional
        The jaw values are raw gauge counts; this turns them into degrees
        and is stored with the session. By default the values are degrees.
    euler : str, default="sxyz"
        The Euler convention of logged orientations (see
        :func:`euler_sequence`): tf's ``euler_from_quaternion`` default.
    angle_unit : {"deg", "rad"}, default="deg"
        Unit of logged Euler angles.
    pose_orientation : {"euler", "quaternion-xyz"}, default="euler"
        CSV poses: what the three orientation columns hold (Euler angles,
        or the x, y, z of a quaternion whose w >= 0 was not written).
    position_unit : {"m", "cm", "mm"}, default="m"
        Unit of logged positions (handtool's is mm).
    max_jump_s : float, default=1.0
        A clock step larger than this is a clock event (see
        :func:`._import_quality.fix_times`).
    hand_model : HandModel, optional
    """

    names: Mapping[str, str] = field(default_factory=dict)
    imu_order: Sequence[str] | None = None
    jaw_channel: str | None = None
    jaw_calibration: Any = None
    euler: str = "sxyz"
    angle_unit: str = "deg"
    pose_orientation: str = "euler"
    position_unit: str = "m"
    max_jump_s: float = 1.0
    hand_model: HandModel | None = None

    def __post_init__(self) -> None:
        euler_sequence(self.euler)
        if self.angle_unit not in ANGLE_UNITS:
            raise ValueError(
                f"angle_unit={self.angle_unit!r} is not one of {ANGLE_UNITS!r}."
            )
        if self.position_unit not in POSITION_UNITS:
            raise ValueError(
                f"position_unit={self.position_unit!r} is not one of "
                f"{tuple(POSITION_UNITS)!r}."
            )
        if self.pose_orientation not in POSE_ORIENTATIONS:
            raise ValueError(
                f"pose_orientation={self.pose_orientation!r} is not one of "
                f"{POSE_ORIENTATIONS!r}."
            )
        check_number("max_jump_s", self.max_jump_s)
        self.names = dict(self.names)
        if self.jaw_calibration is not None and isinstance(
            self.jaw_calibration, Mapping
        ):
            from ..calibration import JawCalibration

            self.jaw_calibration = JawCalibration.from_dict(dict(self.jaw_calibration))
        model = self.model
        order = list(self.imu_order or model.sensor_names)
        unknown = [s for s in order if s not in model.sensor_names]
        if len(order) != model.n_sensors or unknown or len(set(order)) != len(order):
            raise ValueError(
                f"imu_order {order!r} must name each of the hand model's "
                f"{model.n_sensors} sensors once (unknown: {unknown!r}); its sensors: "
                f"{list(model.sensor_names)!r}."
            )
        self.imu_order = order

    @property
    def model(self) -> HandModel:
        return self.hand_model or default_hand_model()

    def name_of(self, role: str, default: str) -> str:
        """The file's name for a role (``""``: left out)."""
        return str(self.names.get(role, default))

    def tools(self, defaults: Mapping[str, str]) -> dict[str, str]:
        """Tool role -> the file's name for it, defaults and extras, none left out."""
        out = {k: self.name_of(k, v) for k, v in defaults.items()}
        for role, name in self.names.items():
            if role not in GLOVE_ROLES and role not in out:
                out[role] = str(name)
        return {k: v for k, v in out.items() if v}

    def roles(self, defaults: Mapping[str, str]) -> dict[str, str]:
        """Role -> the file's name for it: the glove's and the tools', none left out."""
        glove = {r: self.name_of(r, defaults[r]) for r in GLOVE_ROLES if r in defaults}
        tools = self.tools({k: v for k, v in defaults.items() if k not in GLOVE_ROLES})
        return {k: v for k, v in {**glove, **tools}.items() if v}

    def to_dict(self) -> dict[str, Any]:
        return {
            "names": dict(self.names),
            "imu_order": list(self.imu_order or []),
            "jaw_channel": self.jaw_channel,
            "jaw_calibration": self.jaw_calibration is not None,
            "euler": self.euler,
            "euler_scipy": euler_sequence(self.euler),
            "angle_unit": self.angle_unit,
            "pose_orientation": self.pose_orientation,
            "position_unit": self.position_unit,
            "max_jump_s": self.max_jump_s,
        }


def parse_channel_spec(spec: str) -> tuple[str, int | None]:
    """``"NAME[INDEX]"`` -> ``("NAME", INDEX)``; ``"NAME"`` -> ``("NAME", None)``.

    Examples
    --------
    >>> parse_channel_spec("/hand_joints_array[15]"), parse_channel_spec("Tool")
    (('/hand_joints_array', 15), ('Tool', None))
    """
    m = re.fullmatch(r"\s*(.*?)\s*(?:\[\s*(\d+)\s*\])?\s*", str(spec))
    if m is None or not m.group(1):
        raise ValueError(
            f"jaw channel {spec!r}: give a name, or NAME[INDEX] for one value of an "
            "array (e.g. /hand_joints_array[15])."
        )
    return m.group(1), None if m.group(2) is None else int(m.group(2))


def jaw_channel(
    name: str,
    index: int | None,
    t_ns: NDArray[np.int64],
    values: NDArray[np.float64],
    file: str,
) -> Channel:
    """The jaw's channel: a whole array with the jaw's index, or a scalar."""
    if index is None:
        return Channel("jaw", name, t_ns, values[:, :1], "scalar")
    if index >= values.shape[1]:
        raise ValueError(
            f"{file}: --jaw-channel {name}[{index}]: {name} has {values.shape[1]} "
            "values per sample."
        )
    return Channel("jaw", f"{name}[{index}]", t_ns, values, "array", index=index)


def millidegree_calibration() -> Any:
    """The jaw calibration of values logged in degrees, kept as thousandths."""
    from ..calibration import JawCalibration

    return JawCalibration(
        angles=(0.0, 1.0),
        counts=(0.0, MILLIDEGREES),
        offset=0.0,
        tare_angle=0.0,
        extrapolate="linear",
        meta={"source": "handtool import: jaw logged in degrees, stored x 1000"},
    )


def _stream(
    name: str,
    t_ns: NDArray[np.int64],
    fields: dict[str, Any],
    units: dict[str, str],
    source: str,
) -> Stream:
    """A stream on the source's clock, which stands in for the device's.

    ``host_ns`` is the logged time. Where the alignment reads a device clock
    it finds the same time: the glove streams (``imu``, ``hx711``) carry it as
    ``device_time_us`` with consecutive counters (a dropped row is no missing
    device sample); the tracker's counter is the time in microseconds, with
    ``meta["rate_hz"]`` saying so (which also makes the HX711's centring on
    its conversion period half a microsecond: imported values are stamped
    when they were measured).
    """
    t = np.asarray(t_ns, dtype=np.int64)
    us = t // 1000
    glove = name in ("imu", "hx711", "joint_angles")
    if glove:
        fields = {**fields, "device_time_us": us}
        units = {**units, "device_time_us": "us"}
    return Stream(
        name=name,
        host_ns=t,
        counter=np.arange(len(t), dtype=np.int64) if glove else us,
        fields=fields,
        units=units,
        meta={"rate_hz": 1e6, "imported_from": source},
    )


def _imu(ch: Channel, opts: ImportOptions, report: ImportReport) -> Stream | None:
    model = opts.model
    n_s = model.n_sensors
    per = 3 if ch.layout == "euler" else 4
    v = ch.values
    if v.shape[1] < per * n_s:
        raise ValueError(
            f"{report.source}: {ch.source} has {v.shape[1]} values per row; "
            f"{n_s} IMUs need {per * n_s}."
        )
    v = v[:, : per * n_s]
    quality = report.channels.setdefault("imu", ChannelQuality())
    keep = sample_mask(ch.t_ns, v, quality)
    v = v[keep].reshape(-1, n_s, per)
    if ch.layout == "euler":
        unit = opts.angle_unit
        finite = v[np.isfinite(v)]
        if unit == "deg" and len(finite) > 50 and np.abs(finite).max() <= np.pi:
            report.warnings.append(
                "every IMU angle is within +-pi: they look like radians (tf's "
                "euler_from_quaternion gives radians); if so, import again with "
                "--angle-unit rad"
            )
        q = logged_euler_to_quaternion(v, opts.euler, unit=unit)
        q[(v == 0).all(axis=-1)] = np.nan  # a sensor not yet sending
    else:
        q = _xyzw_to_wxyz(v)
    order = list(opts.imu_order or model.sensor_names)  # a list since __post_init__
    index = [order.index(s) for s in model.sensor_names]
    q = q[:, index]
    valid = np.isfinite(q).all(axis=-1)
    report.notes["imu_layout"] = ch.layout
    if not len(q):
        return None
    return _stream(
        "imu",
        ch.t_ns[keep],
        {"quaternion": q, "valid": valid},
        {"quaternion": "1", "valid": "1"},
        ch.source,
    )


def _pose(
    ch: Channel, opts: ImportOptions, report: ImportReport
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    quality = report.channels.setdefault(ch.role, ChannelQuality())
    keep = sample_mask(ch.t_ns, ch.values, quality)
    v = ch.values[keep]
    pos = v[:, :3] * POSITION_UNITS[opts.position_unit]
    rot = v[:, 3:]
    if ch.layout == "euler":
        if opts.angle_unit == "deg" and len(rot) > 50 and np.abs(rot).max() <= 1.0:
            report.warnings.append(
                f"{ch.role}: every orientation value is within +-1: they look like a "
                "quaternion's x, y, z, not Euler angles in degrees; if so, import "
                "again with --pose-orientation quaternion-xyz"
            )
        q = logged_euler_to_quaternion(rot, opts.euler, unit=opts.angle_unit)
    elif ch.layout == "quaternion-xyz":
        w = np.sqrt(np.clip(1.0 - np.sum(rot**2, axis=1, keepdims=True), 0.0, None))
        q = _xyzw_to_wxyz(np.concatenate([rot, w], axis=1))
    else:
        q = _xyzw_to_wxyz(rot)
    return ch.t_ns[keep], q, pos


def _merge_tools(
    poses: dict[
        str, tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]
    ],
) -> Stream | None:
    """One Polaris stream from per-tool samples: a sample per camera frame.

    Tools published separately (one ROS message each) for one camera frame
    arrive microseconds apart; samples of different tools closer than half
    the shortest tool period are one frame. A tool missing from a frame is
    NaN there, as the recorder writes a tool the camera did not see.
    """
    poses = {k: v for k, v in poses.items() if len(v[0])}
    if not poses:
        return None
    periods = [np.median(np.diff(t)) for t, _, _ in poses.values() if len(t) > 2]
    window = int(0.5 * min(periods)) if periods else 0
    names = list(poses)
    t_all = np.concatenate([poses[k][0] for k in names])
    who = np.concatenate([np.full(len(poses[k][0]), i) for i, k in enumerate(names)])
    idx = np.concatenate([np.arange(len(poses[k][0])) for k in names])
    order = np.lexsort((who, t_all))
    t_all, who, idx = t_all[order], who[order], idx[order]
    frame = np.zeros(len(t_all), dtype=np.int64)
    start, seen, f = int(t_all[0]), {int(who[0])}, 0
    for i in range(1, len(t_all)):
        w = int(who[i])
        if t_all[i] - start > window or w in seen:
            f += 1
            start, seen = int(t_all[i]), set()
        seen.add(w)
        frame[i] = f
    n = f + 1
    frame_t = np.full(n, np.iinfo(np.int64).max)
    np.minimum.at(frame_t, frame, t_all)
    fields: dict[str, Any] = {}
    units: dict[str, str] = {}
    for i, k in enumerate(names):
        _, q, p = poses[k]
        qq, pp = np.full((n, 4), np.nan), np.full((n, 3), np.nan)
        sel = who == i
        qq[frame[sel]] = q[idx[sel]]
        pp[frame[sel]] = p[idx[sel]]
        seen_mask = np.isfinite(qq).all(axis=1) & np.isfinite(pp).all(axis=1)
        fields[f"{k}/quaternion"] = qq
        fields[f"{k}/translation"] = pp
        fields[f"{k}/error"] = np.where(seen_mask, 0.0, np.nan)
        fields[f"{k}/status"] = np.where(seen_mask, 1, 0).astype(np.uint32)
        units.update(
            {
                f"{k}/quaternion": "1",
                f"{k}/translation": "mm",
                f"{k}/error": "mm",
                f"{k}/status": "1",
            }
        )
    return _stream("polaris", frame_t, fields, units, "tracker topics")


def build_streams(
    channels: Sequence[Channel], opts: ImportOptions, report: ImportReport
) -> tuple[dict[str, Stream], dict[str, Any]]:
    """handtool streams and calibrations from logged channels."""
    streams: dict[str, Stream] = {}
    poses = {}
    jaw: Channel | None = None
    for ch in channels:
        if ch.role == "imu":
            imu = _imu(ch, opts, report)
            if imu is not None:
                streams["imu"] = imu
        elif ch.role == "joints":
            model = opts.model
            quality = report.channels.setdefault("joints", ChannelQuality())
            keep = sample_mask(ch.t_ns, ch.values, quality)
            angles = ch.values[keep, : model.n_joints]
            if angles.shape[1] == model.n_joints and len(angles):
                streams["joint_angles"] = _stream(
                    "joint_angles",
                    ch.t_ns[keep],
                    {"angles": angles},
                    {"angles": "deg"},
                    ch.source,
                )
        elif ch.role == "jaw":
            jaw = ch
        else:
            poses[ch.role] = _pose(ch, opts, report)
    polaris = _merge_tools(poses)
    if polaris is not None:
        streams["polaris"] = polaris
    calibrations: dict[str, Any] = {}
    if jaw is not None:
        # A jaw inside an array (the study's 16th joint value) is a measurement
        # where its array's row is one; a jaw topic of its own may rest at 0 or
        # hold one value for a while: every message of it counts.
        quality = report.channels.setdefault("jaw", ChannelQuality())
        whole = jaw.index is not None
        keep = sample_mask(
            jaw.t_ns,
            jaw.values,
            quality,
            zero_is_missing=whole,
            repeats_are_stale=whole,
        )
        values = jaw.values[keep, jaw.index if whole else 0]
        if opts.jaw_calibration is not None:
            counts = np.round(values)
            calibrations["jaw"] = opts.jaw_calibration
        else:
            counts = np.round(values * MILLIDEGREES)
            calibrations["jaw"] = millidegree_calibration()
        if len(counts):
            streams["hx711"] = _stream(
                "hx711",
                jaw.t_ns[keep],
                {"counts": counts.astype(np.int32)},
                {"counts": "counts"},
                jaw.source,
            )
    return streams, calibrations
