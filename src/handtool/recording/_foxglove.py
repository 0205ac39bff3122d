"""Foxglove views of the streams: the glove as a skeleton, the tools as poses.

The glove's IMUs give each segment's orientation in the IMU world frame, not
positions, so the skeleton needs segment lengths. Each sensor's frame is
placed at the joint at its proximal end, given as an offset in its parent
segment's frame (x distal, y towards the thumb on a right hand, z dorsal; see
:mod:`handtool.hand`), so Foxglove composes the tree into a hand whose
fingers bend as the glove's do. The offsets below are an adult hand's
(millimetres); pass your own to :class:`~handtool.recording.Recorder`.

Frames: ``world`` holds ``polaris`` (the camera frame, identity) and
``glove`` (the IMU world frame, placed at ``glove_origin``; by default at the
first position the Polaris reports for the wrist marker, so the hand appears
beside the tool). ``glove/<sensor>`` are the segments, ``glove/<finger>_tip``
the fingertips, ``polaris/<tool>`` the tracked tools.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .._quaternion import qconj, qmul
from ..calibration import static_pose_reference
from ..hand import HandModel, default_hand_model
from ._codec import foxglove_time

#: Joint positions of the default glove's segments in their parent segment's
#: frame, mm (x distal, y radial, z dorsal). Names ending in ``_tip`` are
#: fingertips hung from the named segment.
DEFAULT_SEGMENT_OFFSETS_MM: dict[str, tuple[float, float, float]] = {
    "forearm": (0.0, 0.0, 0.0),
    "hand": (250.0, 0.0, 0.0),
    "th_base": (20.0, 25.0, -10.0),
    "th_metacarpal": (15.0, 0.0, 0.0),
    "th_proximal": (45.0, 0.0, 0.0),
    "th_distal": (32.0, 0.0, 0.0),
    "ff_proximal": (85.0, 20.0, 0.0),
    "ff_middle": (45.0, 0.0, 0.0),
    "ff_distal": (25.0, 0.0, 0.0),
    "mf_proximal": (90.0, 0.0, 0.0),
    "mf_middle": (50.0, 0.0, 0.0),
    "mf_distal": (30.0, 0.0, 0.0),
    "th_distal_tip": (25.0, 0.0, 0.0),
    "ff_distal_tip": (20.0, 0.0, 0.0),
    "mf_distal_tip": (22.0, 0.0, 0.0),
}
#: Offset used for a sensor of a custom hand model not in the table.
FALLBACK_OFFSET_MM = (40.0, 0.0, 0.0)

_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
_ZERO = {"x": 0.0, "y": 0.0, "z": 0.0}


def _quat_dict(q: np.ndarray) -> dict[str, float]:
    return {"x": float(q[1]), "y": float(q[2]), "z": float(q[3]), "w": float(q[0])}


def _vec_dict(v: Sequence[float] | np.ndarray) -> dict[str, float]:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _transform(
    stamp: dict[str, int], parent: str, child: str, t: Any, r: Any
) -> dict[str, Any]:
    return {
        "timestamp": stamp,
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": t,
        "rotation": r,
    }


class GloveSkeleton:
    """Turns one IMU sample into a ``foxglove.FrameTransforms`` message.

    Parameters
    ----------
    hand_model : HandModel
        Sensor order and kinematic tree.
    segment_offsets_mm : mapping, optional
        Overrides of :data:`DEFAULT_SEGMENT_OFFSETS_MM`.
    mounts : array-like of shape (n_sensors, 4), optional
        Sensor-to-segment rotations (w, x, y, z) from a static-pose
        calibration; segment = sensor * mount. Identity when omitted.

    Examples
    --------
    >>> from handtool.hand import default_hand_model
    >>> sk = GloveSkeleton(default_hand_model())
    >>> q = np.tile([1.0, 0.0, 0.0, 0.0], (12, 1))
    >>> msg = sk.message(1_500_000_000, q, np.ones(12, bool), origin_m=(0, 0, 0))
    >>> len(msg["transforms"]), msg["transforms"][2]["child_frame_id"]
    (16, 'glove/hand')
    """

    def __init__(
        self,
        hand_model: HandModel,
        *,
        segment_offsets_mm: Mapping[str, Sequence[float]] | None = None,
        mounts: Any = None,
    ) -> None:
        offsets = {**DEFAULT_SEGMENT_OFFSETS_MM, **dict(segment_offsets_mm or {})}
        names = list(hand_model.sensor_names)
        self.names = names
        self.frames = [f"glove/{n}" for n in names]
        parents = {s.name: s.parent for s in hand_model.sensors}
        self.root = names.index(hand_model.root)
        self.edges = []  # (parent index, child index, offset in metres)
        for p, c in hand_model.edges():
            off = np.asarray(offsets.get(c, FALLBACK_OFFSET_MM), float) / 1000.0
            self.edges.append((names.index(p), names.index(c), _vec_dict(off)))
        has_child = {p for p in parents.values() if p is not None}
        self.tips = []
        for i, n in enumerate(names):
            if n not in has_child and n != hand_model.root:
                tip_mm = offsets.get(f"{n}_tip", FALLBACK_OFFSET_MM)
                tip = n.rsplit("_", 1)[0] + "_tip" if "_" in n else n + "_tip"
                self.tips.append(
                    (i, f"glove/{tip}", _vec_dict(np.asarray(tip_mm) / 1000.0))
                )
        self._p = np.array([e[0] for e in self.edges], dtype=np.intp)
        self._c = np.array([e[1] for e in self.edges], dtype=np.intp)
        if mounts is None:
            self.mounts = None
        else:
            m = np.asarray(mounts, dtype=np.float64)
            if m.shape != (len(names), 4):
                raise ValueError(
                    f"mounts must have shape ({len(names)}, 4) (w, x, y, z per "
                    f"sensor), got {m.shape!r}."
                )
            self.mounts = m / np.linalg.norm(m, axis=1, keepdims=True)

    def message(
        self,
        host_ns: int,
        quaternion: Any,
        valid: Any,
        *,
        origin_m: Sequence[float],
    ) -> dict[str, Any] | None:
        """FrameTransforms for one sample; ``None`` if the root is invalid.

        A segment whose sensor or parent is invalid is left out for this
        sample (Foxglove keeps showing its last transform).
        """
        q = np.asarray(quaternion, dtype=np.float64)
        ok = np.asarray(valid, dtype=bool) & np.isfinite(q).all(axis=1)
        if not ok[self.root]:
            return None
        if self.mounts is not None:
            q = qmul(q, self.mounts)
        rel = qmul(qconj(q[self._p]), q[self._c])
        stamp = foxglove_time(host_ns)
        out = [
            _transform(stamp, "world", "glove", _vec_dict(origin_m), _IDENTITY),
            _transform(
                stamp, "glove", self.frames[self.root], _ZERO, _quat_dict(q[self.root])
            ),
        ]
        for k, (p, c, off) in enumerate(self.edges):
            if ok[p] and ok[c]:
                out.append(
                    _transform(
                        stamp, self.frames[p], self.frames[c], off, _quat_dict(rel[k])
                    )
                )
        for i, frame, off in self.tips:
            out.append(_transform(stamp, self.frames[i], frame, off, _IDENTITY))
        return {"transforms": out}


def polaris_tools(fields: Mapping[str, Any]) -> list[str]:
    """Tool names in a Polaris sample (fields ``<tool>/quaternion``)."""
    return [k[: -len("/quaternion")] for k in fields if k.endswith("/quaternion")]


def polaris_messages(
    host_ns: int, fields: Mapping[str, Any], tools: Sequence[str]
) -> tuple[dict[str, dict[str, Any]], dict[str, Any]]:
    """PoseInFrame per visible tool and one FrameTransforms for all of them.

    Translations go from millimetres to metres. A tool the camera does not
    see (NaN pose) gets no message for this sample.
    """
    stamp = foxglove_time(host_ns)
    poses: dict[str, dict[str, Any]] = {}
    transforms = [_transform(stamp, "world", "polaris", _ZERO, _IDENTITY)]
    for tool in tools:
        q = np.asarray(fields[f"{tool}/quaternion"], dtype=np.float64)
        t = np.asarray(fields[f"{tool}/translation"], dtype=np.float64) / 1000.0
        if not (np.isfinite(q).all() and np.isfinite(t).all()):
            continue
        pos, rot = _vec_dict(t), _quat_dict(q)
        poses[tool] = {
            "timestamp": stamp,
            "frame_id": "polaris",
            "pose": {"position": pos, "orientation": rot},
        }
        transforms.append(_transform(stamp, "polaris", f"polaris/{tool}", pos, rot))
    return poses, {"transforms": transforms}


def mounts_from_static_pose(static_pose: Any, hand_model: HandModel | None) -> Any:
    """Skeleton mounts that make the static pose a straight hand, or None.

    With a segment = sensor * mount, ``mount = inv(static orientation)``
    puts every segment at identity in the static pose. A
    :class:`~handtool.calibration.StaticPose` is put in the hand model's
    sensor order first (by name; CalibrationError if it lacks a sensor);
    a plain mapping with ``sensor_names`` is read the same way.
    """
    model = hand_model or default_hand_model()
    if isinstance(static_pose, Mapping) and "sensor_names" not in static_pose:
        return None  # not a pose this can place on the skeleton
    reference = static_pose_reference(static_pose, model)
    if reference is None or reference.shape != (4 * model.n_sensors,):
        return None
    return qconj(reference.reshape(-1, 4))
