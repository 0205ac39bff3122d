"""One simulated session's physics: motion, grip, mountings, camera, gauge.

:class:`SessionModel` turns instants on the common time base into noise-free
kinematics (joint angles, segment orientations, the tool in the hand, the
markers in the camera frame, the tool relative to the wrist marker, the
jaw). The device streams and the quick dataset both read it; neither adds
anything the other would not see.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .._quaternion import (
    Components,
    qaxis,
    qcanonical,
    qconj,
    qexp,
    qfrom_euler,
    qfrom_matrix,
    qmul,
    qrotate,
)
from ..dataset import TOOL_EULER_SEQ
from ..hand import HandModel
from . import _grip as gr
from ._kinematics import euler_of, segment_components, segment_quaternions
from ._motion import Motion
from ._signals import chunks
from ._surgeon import SYNERGY_NAMES, Surgeon

# The handles are squeezed directly, so the jaw lags the fingers less than
# the tool's orientation does (a share of the surgeon's grip lag).
JAW_LAG_SHARE = 0.25

# Where the markers sit (mm): the wrist marker on the dorsal distal forearm,
# its plate tilted towards the camera; the tool marker behind and above the
# grip on the instrument.
_WRIST_MARKER_MM = np.array([-45.0, 0.0, 32.0])
_WRIST_MARKER_TILT_DEG = 25.0
_TOOL_MARKER_MM = np.array([-55.0, 0.0, 30.0])
_CAMERA_MM = np.array([1300.0, -250.0, 950.0])
_CAMERA_TARGET_MM = np.array([100.0, 0.0, -60.0])


def _random_rotations(
    rng: np.random.Generator, n: int, rms_deg: float
) -> NDArray[np.float64]:
    """Small random rotations with ``rms_deg`` RMS angle."""
    return qexp(rng.normal(0.0, np.radians(rms_deg) / np.sqrt(3.0), (n, 3)))


def camera_pose() -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Camera-to-world rotation and camera position (mm) in the world.

    The camera frame follows NDI: the measurement volume lies along the
    camera's negative z axis, so tracked positions have z around -1600 mm.
    """
    look = _CAMERA_TARGET_MM - _CAMERA_MM
    z = -look / np.linalg.norm(look)
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return qfrom_matrix(np.stack([x, y, z], axis=-1)), _CAMERA_MM.copy()


class SessionModel:
    """Noise-free kinematics of one session at any instants.

    Parameters
    ----------
    hand_model : HandModel
    surgeon : Surgeon
    tasks : tuple of str
    duration_s : float
    rng : dict of numpy Generators
        Children ``"motion"`` and ``"mounting"``.
    static_pose_s, transition_s : float
    mounting_deg : float
        RMS angle of each IMU's rotation on its segment (the hand IMU
        defines the anatomical axes and has none).
    wrist_marker_deg : float
        RMS angle of the session's wrist-marker strapping offset.

    Attributes
    ----------
    rest_posture_deg : ndarray of shape (15,)
        The surgeon's relaxed posture closed on the instrument's handles
        (:func:`._grip.closed_grip`); the motion moves about it.
    """

    def __init__(
        self,
        hand_model: HandModel,
        surgeon: Surgeon,
        tasks: tuple[str, ...],
        duration_s: float,
        rng: dict[str, np.random.Generator],
        *,
        static_pose_s: float = 0.0,
        transition_s: float = 1.0,
        mounting_deg: float = 10.0,
        wrist_marker_deg: float = 2.0,
    ) -> None:
        gr.check_model(hand_model)
        self.hand_model = hand_model
        self.surgeon = surgeon
        self._hand = hand_model.sensor_index("hand")
        if hand_model.sensors[self._hand].parent != "forearm":
            raise ValueError(
                f"hand_model {hand_model.name!r}: the 'hand' sensor must hang from "
                "'forearm' (the wrist joints), as in the default glove."
            )
        edge = [
            (e.seq, e.columns)
            for e in hand_model.kinematic_plan.edges
            if e.child == self._hand
        ]
        self._wrist_edge = edge[0] if edge else ("YZX", (-1, -1, -1))
        self._wrist_cols = [col for col in self._wrist_edge[1] if col >= 0]
        self.grip = gr.Grip.of(surgeon)
        # The surgeon's relaxed grip closes on the instrument's handles.
        pinch_roll = [SYNERGY_NAMES.index("pinch"), SYNERGY_NAMES.index("roll")]
        self.rest_posture_deg = gr.closed_grip(
            hand_model,
            self.grip,
            np.asarray(surgeon.rest_posture_deg, dtype=np.float64),
            np.asarray(surgeon.synergies, dtype=np.float64)[:, pinch_roll],
            self._segments_in_hand,
        )
        self.motion = Motion(
            hand_model,
            surgeon.replace(rest_posture_deg=self.rest_posture_deg),
            tasks,
            duration_s,
            rng["motion"],
            static_pose_s=static_pose_s,
            transition_s=transition_s,
        )
        r = rng["mounting"]
        mount = _random_rotations(r, hand_model.n_sensors, mounting_deg)
        mount[self._hand] = (1.0, 0.0, 0.0, 0.0)
        self.imu_mounting = qcanonical(mount)
        tilt = qaxis("y", np.radians(_WRIST_MARKER_TILT_DEG))
        self.wrist_marker_rotation = qcanonical(
            qmul(tilt, _random_rotations(r, 1, wrist_marker_deg)[0])
        )
        self.wrist_marker_offset_mm = _WRIST_MARKER_MM + r.normal(0.0, 3.0, 3)
        self.tool_marker_offset_mm = _TOOL_MARKER_MM.copy()
        self.camera_rotation, self.camera_position_mm = camera_pose()

    @property
    def duration_s(self) -> float:
        return self.motion.duration_s

    def _segments_in_hand(self, joints: NDArray[np.float64]) -> list[Components | None]:
        """Segment orientations in the hand frame, as component arrays.

        With the wrist joints zeroed, the hand's frame is the forearm's, the
        root of the forward kinematics.
        """
        joints = joints.copy()
        joints[:, self._wrist_cols] = 0.0
        return segment_components(self.hand_model, joints)

    def _hand_in_forearm(self, joints: NDArray[np.float64]) -> NDArray[np.float64]:
        """The hand's orientation in the forearm frame: the wrist joints alone."""
        seq, cols = self._wrist_edge
        euler = np.zeros((joints.shape[0], 3))
        for k, col in enumerate(cols):
            if col >= 0:
                euler[:, k] = np.radians(joints[:, col])
        return qfrom_euler(seq, euler)

    # ----------------------------------------------------------- kinematics
    def tool_in_hand(
        self, t: NDArray[np.float64], slip_deg: NDArray[np.float64] | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Tool rotation and origin in the hand frame at ``t``.

        The fingers are read ``grip_lag_s`` earlier (grip compliance).
        """
        lagged = t - self.surgeon.grip_lag_s
        joints = self.motion.joints(lagged)
        seg = self._segments_in_hand(joints)
        if slip_deg is None:
            slip_deg = self.motion.evaluate(t)["slip_deg"]
        return gr.tool_in_hand(self.hand_model, self.grip, seg, np.radians(slip_deg))

    def jaw(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """Jaw angle (deg) at ``t``."""
        out = np.empty(t.shape[0])
        for lo, hi in chunks(t.shape[0]):
            out[lo:hi] = self._jaw(t[lo:hi])
        return out

    def _jaw(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        # The handles' friction filters the finger tremor out of the jaw.
        lagged = t - JAW_LAG_SHARE * self.surgeon.grip_lag_s
        seg = self._segments_in_hand(self.motion.joints(lagged, tremor=False))
        jaw = gr.jaw_from_aperture(gr.aperture(self.hand_model, self.grip, seg))
        if self.motion.static_pose_s > 0:
            jaw = jaw * np.clip((t - self.motion.hold_from_s) / 0.5, 0.0, 1.0)
        return jaw

    def kinematics(
        self,
        t: NDArray[np.float64],
        *,
        segments: bool = True,
        angles: bool = True,
        jaw: bool = True,
    ) -> dict[str, NDArray]:
        """:meth:`kinematics_chunk` over cache-sized pieces of ``t``, joined."""
        t = np.asarray(t, dtype=np.float64)
        out: dict[str, NDArray] = {}
        for lo, hi in chunks(t.shape[0]):
            part = self.kinematics_chunk(
                t[lo:hi], segments=segments, angles=angles, jaw=jaw
            )
            if not out:
                out = {
                    k: np.empty((t.shape[0], *v.shape[1:]), dtype=v.dtype)
                    for k, v in part.items()
                }
            for k, v in part.items():
                out[k][lo:hi] = v
        if not out:
            empty = self.kinematics_chunk(
                np.zeros(1), segments=segments, angles=angles, jaw=jaw
            )
            out = {k: np.asarray(v)[:0] for k, v in empty.items()}
        return out

    def kinematics_chunk(
        self,
        t: NDArray[np.float64],
        *,
        segments: bool = True,
        angles: bool = True,
        jaw: bool = True,
    ) -> dict[str, NDArray]:
        """Everything noise-free at instants ``t`` (see :class:`SessionTruth`).

        Keys: joints, segments (world, (n, n_sensors, 4)) when asked,
        q_forearm, p_forearm, slip_deg, task_weights, held, jaw, and the
        poses: wrist_q/wrist_p and tool_q/tool_p (camera frame; the tool is
        NaN while not held), rel_q/rel_p (tool relative to the wrist marker)
        and tool_angles (roll, pitch, yaw in :data:`TOOL_EULER_SEQ`).
        """
        t = np.asarray(t, dtype=np.float64)
        mo = self.motion.evaluate(t)
        out: dict[str, NDArray] = dict(mo)
        if segments:
            out["segments"] = segment_quaternions(
                self.hand_model, mo["joints"], mo["q_forearm"]
            )
        q_tool, origin = self.tool_in_hand(t, mo["slip_deg"])
        q_hand = self._hand_in_forearm(mo["joints"])
        poses = self.poses(mo["q_forearm"], mo["p_forearm"], q_hand, q_tool, origin)
        held = self.motion.held(t)
        for key in ("tool_q", "tool_p", "rel_q", "rel_p"):
            poses[key][~held] = np.nan
        out.update(poses)
        out["held"] = held
        if jaw:
            out["jaw"] = self._jaw(t)
        if angles:
            out["tool_angles"] = euler_of(poses["rel_q"], TOOL_EULER_SEQ)
        return out

    def poses(self, q_f, p_f, q_hand, q_tool, origin) -> dict[str, NDArray[np.float64]]:
        """Marker poses in the camera frame and the tool relative to the wrist."""
        q_wm = self.wrist_marker_rotation
        tool_in_hand_p = origin + qrotate(q_tool, self.tool_marker_offset_mm)
        # Forearm frame.
        rel_f_q = qmul(q_hand, q_tool)
        rel_f_p = qrotate(q_hand, tool_in_hand_p)
        # World frame.
        wrist_q_w = qmul(q_f, q_wm)
        wrist_p_w = p_f + qrotate(q_f, self.wrist_marker_offset_mm)
        tool_q_w = qmul(q_f, rel_f_q)
        tool_p_w = p_f + qrotate(q_f, rel_f_p)
        # Camera frame.
        inv_cam = qconj(self.camera_rotation)
        out = {
            "wrist_q": qcanonical(qmul(inv_cam, wrist_q_w)),
            "wrist_p": qrotate(inv_cam, wrist_p_w - self.camera_position_mm),
            "tool_q": qcanonical(qmul(inv_cam, tool_q_w)),
            "tool_p": qrotate(inv_cam, tool_p_w - self.camera_position_mm),
        }
        inv_wm = qconj(q_wm)
        out["rel_q"] = qcanonical(qmul(inv_wm, rel_f_q))
        out["rel_p"] = qrotate(inv_wm, rel_f_p - self.wrist_marker_offset_mm)
        return out
