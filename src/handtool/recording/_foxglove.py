"""Foxglove views of the streams: the glove as a skeleton, the tools as poses.

The glove's IMUs give each segment's orientation in the IMU world frame, not
positions, so the skeleton needs segment lengths. Each sensor's frame is
placed at the joint at its proximal end, given as an offset in its parent
segment's frame (x distal, y towards the thumb on a right hand, z dorsal; see
:mod:`handtool.hand`), so Foxglove composes the tree into a hand whose
fingers bend as the glove's do. The offsets below are an adult hand's
(millimetres); pass your own to :class:`~handtool.recording.Recorder`.

Frames: ``world`` holds ``polaris`` (the camera frame, identity), which
holds ``glove`` (the IMU world frame, placed at ``glove_origin``; by default at the
first position the Polaris reports for the wrist marker, so the hand appears
beside the tool). ``glove/<sensor>`` are the segments, ``glove/<finger>_tip``
the fingertips, ``polaris/<tool>`` the tracked tools.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .._quaternion import qconj, qmul
from ..hand import HandModel, default_hand_model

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


def _msgs() -> Any:
    import foxglove.messages as m

    return m


def _quat(q: np.ndarray) -> Any:
    return _msgs().Quaternion(
        x=float(q[1]), y=float(q[2]), z=float(q[3]), w=float(q[0])
    )


def _vec(v: Sequence[float] | np.ndarray) -> Any:
    return _msgs().Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _identity() -> Any:
    return _msgs().Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)


def stamp(host_ns: int) -> Any:
    """A ``foxglove.messages.Timestamp`` from nanoseconds."""
    sec, nsec = divmod(int(host_ns), 1_000_000_000)
    return _msgs().Timestamp(sec=sec, nsec=nsec)


def _transform(stamp: Any, parent: str, child: str, t: Any, r: Any) -> Any:
    return _msgs().FrameTransform(
        timestamp=stamp,
        parent_frame_id=parent,
        child_frame_id=child,
        translation=t,
        rotation=r,
    )


class GloveSkeleton:
    """Turns one IMU sample into a ``foxglove.FrameTransforms`` message.

    Messages are ``foxglove.messages`` objects of the ``foxglove-sdk``
    (``encode()`` gives their protobuf bytes).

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
    >>> len(sk.last_frames), sk.last_frames[2:4]
    (17, ['glove/forearm', 'glove/hand'])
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
            self.edges.append((names.index(p), names.index(c), tuple(off)))
        has_child = {p for p in parents.values() if p is not None}
        self.tips = []
        for i, n in enumerate(names):
            if n not in has_child and n != hand_model.root:
                tip_mm = offsets.get(f"{n}_tip", FALLBACK_OFFSET_MM)
                tip = n.rsplit("_", 1)[0] + "_tip" if "_" in n else n + "_tip"
                self.tips.append(
                    (i, f"glove/{tip}", tuple(np.asarray(tip_mm) / 1000.0))
                )
        self.last_frames: list[str] = []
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
    ) -> Any:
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
        ts = stamp(host_ns)
        zero = (0.0, 0.0, 0.0)
        rows = [
            ("world", "polaris", zero, None),
            ("polaris", "glove", origin_m, None),
            ("glove", self.frames[self.root], zero, q[self.root]),
        ]
        for k, (p, c, off) in enumerate(self.edges):
            if ok[p] and ok[c]:
                rows.append((self.frames[p], self.frames[c], off, rel[k]))
        for i, frame, off in self.tips:
            rows.append((self.frames[i], frame, off, None))
        self.last_frames = [r[1] for r in rows]
        return _msgs().FrameTransforms(
            transforms=[
                _transform(ts, p, c, _vec(t), _identity() if r is None else _quat(r))
                for p, c, t, r in rows
            ]
        )

    def bones(self, host_ns: int) -> Any:
        """A ``foxglove.SceneUpdate`` drawing every segment as a bone.

        One entity per segment, in the segment's own frame (frame-locked),
        with a line from its joint to each child joint or fingertip, and a
        sphere at the joint; with the transforms of :meth:`message` the
        3D panel draws the hand.
        """
        m = _msgs()
        ts = stamp(host_ns)
        ends: dict[int, list[tuple[float, float, float]]] = {
            i: [] for i in range(len(self.names))
        }
        for p, _c, off in self.edges:
            ends[p].append(off)
        for i, _frame, off in self.tips:
            ends[i].append(off)
        color = m.Color(r=0.95, g=0.75, b=0.55, a=1.0)
        entities = []
        for i, frame in enumerate(self.frames):
            lines = [
                m.LinePrimitive(
                    type=m.LinePrimitiveLineType.LineList,
                    pose=m.Pose(
                        position=_vec((0.0, 0.0, 0.0)), orientation=_identity()
                    ),
                    thickness=0.008,
                    scale_invariant=False,
                    points=[
                        m.Point3(x=0.0, y=0.0, z=0.0),
                        m.Point3(x=e[0], y=e[1], z=e[2]),
                    ],
                    color=color,
                )
                for e in ends[i]
            ]
            joint = m.SpherePrimitive(
                pose=m.Pose(position=_vec((0.0, 0.0, 0.0)), orientation=_identity()),
                size=_vec((0.014, 0.014, 0.014)),
                color=m.Color(r=0.3, g=0.6, b=1.0, a=1.0),
            )
            entities.append(
                m.SceneEntity(
                    timestamp=ts,
                    frame_id=frame,
                    id=self.names[i],
                    frame_locked=True,
                    lines=lines,
                    spheres=[joint],
                )
            )
        return m.SceneUpdate(entities=entities)


def polaris_tools(fields: Mapping[str, Any]) -> list[str]:
    """Tool names in a Polaris sample (fields ``<tool>/quaternion``)."""
    return [k[: -len("/quaternion")] for k in fields if k.endswith("/quaternion")]


def polaris_messages(
    host_ns: int, fields: Mapping[str, Any], tools: Sequence[str]
) -> dict[str, tuple[Any, np.ndarray]]:
    """A ``foxglove.PoseInFrame`` (in frame ``polaris``) per visible tool.

    Returns ``{tool: (message, translation in metres)}``. Translations go
    from millimetres to metres. A tool the camera does not see (NaN pose)
    gets no message for this sample.
    """
    m = _msgs()
    ts = stamp(host_ns)
    poses: dict[str, tuple[Any, np.ndarray]] = {}
    for tool in tools:
        q = np.asarray(fields[f"{tool}/quaternion"], dtype=np.float64)
        t = np.asarray(fields[f"{tool}/translation"], dtype=np.float64) / 1000.0
        if not (np.isfinite(q).all() and np.isfinite(t).all()):
            continue
        poses[tool] = (
            m.PoseInFrame(
                timestamp=ts,
                frame_id="polaris",
                pose=m.Pose(position=_vec(t), orientation=_quat(q)),
            ),
            t,
        )
    return poses


def mounts_from_static_pose(static_pose: Any, hand_model: HandModel | None) -> Any:
    """Skeleton mounts that make the static pose a straight hand, or None.

    With a segment = sensor * mount, ``mount = inv(static orientation)``
    puts every segment at identity in the static pose. The pose is read by
    :func:`~handtool.calibration.static_pose_reference`, the one converter of
    static poses: a :class:`~handtool.calibration.StaticPose` or its dict is
    put in the hand model's sensor order by name (CalibrationError if it
    lacks a sensor); None where the pose has not one quaternion per sensor.
    """
    from ..calibration import static_pose_reference

    model = hand_model or default_hand_model()
    reference = static_pose_reference(static_pose, model)
    if reference is None or reference.size != 4 * model.n_sensors:
        return None
    return qconj(reference.reshape(-1, 4))
