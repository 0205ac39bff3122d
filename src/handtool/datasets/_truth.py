"""SessionTruth: the noise-free ground truth of a simulated session."""

from __future__ import annotations

from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._hardware import DeviceClock, JawGauge
from ._model import SessionModel
from ._streams import IMUOptions

__all__ = ["SessionTruth"]


class SessionTruth:
    """Noise-free ground truth of a simulated session.

    Arrays are on the common time base: the host's monotonic clock, shifted
    so that the session starts at 0 (``host_ns = host_t0_ns + t * 1e9``), on
    a regular grid at ``truth_rate``. They are computed on first access. Use
    :meth:`evaluate` for the same quantities at any other instants.

    Attributes
    ----------
    t : ndarray of shape (n,)
        Seconds since the session start.
    host_t0_ns : int
        Host monotonic time of ``t = 0``.
    joint_angles : ndarray of shape (n, n_joints)
        Degrees, in the hand model's joint order.
    segment_quaternions : ndarray of shape (n, n_sensors, 4)
        Segment-to-world orientations, (w, x, y, z), without mounting offsets
        or sensor errors (the world: x forward, y left, z up).
    tool_angles : ndarray of shape (n, 3)
        Tool roll, pitch, yaw relative to the wrist marker in degrees, Euler
        sequence :data:`TOOL_EULER_SEQ`; NaN while the tool is not held.
    jaw : ndarray of shape (n,)
        Jaw angle, degrees, within [0, 30].
    targets : ndarray of shape (n, 4)
        ``tool_angles`` and ``jaw`` side by side (roll, pitch, yaw, jaw).
    wrist_quaternion, tool_quaternion : ndarray of shape (n, 4)
        Marker orientations in the camera frame, (w, x, y, z).
    wrist_translation, tool_translation : ndarray of shape (n, 3)
        Marker positions in the camera frame, mm.
    relative_quaternion, relative_translation : ndarray
        The tool marker's pose in the wrist marker's frame,
        ``inv(P_W) * P_T``.
    held : ndarray of bool, shape (n,)
        Whether the tool is in the hand (false during the static pose and
        the pick-up).
    task : ndarray of int, shape (n,)
        Index into ``task_names`` of the task performed.
    task_weights : ndarray of shape (n, n_tasks)
        Blend of the tasks (they cross-fade over two seconds).
    slip_deg : ndarray of shape (n,)
        Roll slip of the tool in the grip, the part of the tool's roll the
        glove cannot see.
    clocks : dict of str to DeviceClock
        ``"board"``, ``"hx711"`` and ``"polaris"``.
    lag_s : float
        True glove-to-tracker lag: how much later the host receives a
        Polaris sample than a glove sample taken at the same instant
        (``clocks["polaris"].latency_s - clocks["board"].latency_s``).
    grip_lag_s : float
        The tool follows the fingers this much later (grip compliance); a
        physical lag, not a clock one.
    jaw_gauge : JawGauge
        The true jaw -> HX711 counts mapping.
    sample_times : dict of str to ndarray
        True instant of every sample of each stream (for HX711 the middle of
        its conversion period).
    imu_mounting : ndarray of shape (n_sensors, 4)
        Each IMU's sensor-to-segment rotation (identity for the hand IMU,
        which defines the anatomical axes).
    imu_heading_deg, imu_heading_drift_deg_per_min : ndarray of shape (n_sensors,)
        IMU mode only (zeros in NDOF): each sensor's yaw reference offset
        about world z and its drift.
    static_pose : ndarray of shape (4 * n_sensors,) or None
        The raw quaternions a perfect static-pose capture would give (the
        reference :class:`handtool.preprocessing.JointAngles` takes as
        ``static_pose``); None without a static pose.
    static_pose_s, hold_from_s : float
        End of the static pose; instant the tool is in the hand.
    wrist_marker_rotation, wrist_marker_offset_mm, tool_marker_offset_mm
        Marker mountings (marker-to-forearm rotation; offsets in the forearm
        and tool frames).
    camera_rotation, camera_position_mm
        The camera's pose in the world (camera-to-world).
    surgeon : Surgeon
    task_names : tuple of str

    Examples
    --------
    >>> from handtool.datasets import simulate_session
    >>> truth = simulate_session(duration_s=5.0, random_state=1).truth
    >>> truth.joint_angles.shape, truth.targets.shape
    ((500, 15), (500, 4))
    >>> bool(truth.held[0]), bool(truth.held[-1])  # static pose first
    (False, True)
    >>> round(truth.lag_s, 3)
    0.017
    >>> truth.evaluate([4.0, 4.5])["jaw"].shape
    (2,)
    """

    def __init__(
        self,
        model: SessionModel,
        *,
        truth_rate: float,
        host_t0_ns: int,
        clocks: dict[str, DeviceClock],
        jaw_gauge: JawGauge,
        sample_times: dict[str, NDArray[np.float64]],
        static_pose: NDArray[np.float64] | None,
        imu_options: IMUOptions,
    ) -> None:
        self._model = model
        self.t = np.arange(0.0, model.duration_s, 1.0 / truth_rate)
        self.truth_rate = float(truth_rate)
        self.host_t0_ns = int(host_t0_ns)
        self.clocks = dict(clocks)
        self.lag_s = float(clocks["polaris"].latency_s - clocks["board"].latency_s)
        self.grip_lag_s = float(model.surgeon.grip_lag_s)
        self.jaw_gauge = jaw_gauge
        self.sample_times = dict(sample_times)
        self.static_pose = static_pose
        self.static_pose_s = float(model.motion.static_pose_s)
        self.hold_from_s = float(model.motion.hold_from_s)
        self.imu_mounting = model.imu_mounting.copy()
        self.imu_heading_deg = imu_options.heading_deg.copy()
        self.imu_heading_drift_deg_per_min = (
            imu_options.heading_drift_deg_per_min.copy()
        )
        self.wrist_marker_rotation = model.wrist_marker_rotation.copy()
        self.wrist_marker_offset_mm = model.wrist_marker_offset_mm.copy()
        self.tool_marker_offset_mm = model.tool_marker_offset_mm.copy()
        self.camera_rotation = model.camera_rotation.copy()
        self.camera_position_mm = model.camera_position_mm.copy()
        self.surgeon = model.surgeon
        self.task_names = model.motion.tasks

    def __repr__(self) -> str:
        return f"SessionTruth(n={self.t.shape[0]}, rate={self.truth_rate:g} Hz, lag_s={self.lag_s:.4f})"

    def evaluate(self, t: ArrayLike) -> dict[str, NDArray[Any]]:
        """The ground truth at any instants ``t`` (s, common time base).

        Returns
        -------
        truth : dict
            Keys ``joint_angles``, ``segment_quaternions``, ``tool_angles``,
            ``jaw``, ``targets``, ``wrist_quaternion``, ``wrist_translation``,
            ``tool_quaternion``, ``tool_translation``,
            ``relative_quaternion``, ``relative_translation``, ``held``,
            ``task``, ``task_weights``, ``slip_deg``, as the attributes.
        """
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        k = self._model.kinematics(t)
        return {
            "joint_angles": k["joints"],
            "segment_quaternions": k["segments"],
            "tool_angles": k["tool_angles"],
            "jaw": k["jaw"],
            "targets": np.column_stack([k["tool_angles"], k["jaw"]]),
            "wrist_quaternion": k["wrist_q"],
            "wrist_translation": k["wrist_p"],
            "tool_quaternion": k["tool_q"],
            "tool_translation": k["tool_p"],
            "relative_quaternion": k["rel_q"],
            "relative_translation": k["rel_p"],
            "held": k["held"],
            "task": self._model.motion.task_index(t),
            "task_weights": k["task_weights"],
            "slip_deg": k["slip_deg"],
        }

    @cached_property
    def _grid(self) -> dict[str, NDArray[Any]]:
        return self.evaluate(self.t)

    joint_angles = property(lambda self: self._grid["joint_angles"])
    segment_quaternions = property(lambda self: self._grid["segment_quaternions"])
    tool_angles = property(lambda self: self._grid["tool_angles"])
    jaw = property(lambda self: self._grid["jaw"])
    targets = property(lambda self: self._grid["targets"])
    wrist_quaternion = property(lambda self: self._grid["wrist_quaternion"])
    wrist_translation = property(lambda self: self._grid["wrist_translation"])
    tool_quaternion = property(lambda self: self._grid["tool_quaternion"])
    tool_translation = property(lambda self: self._grid["tool_translation"])
    relative_quaternion = property(lambda self: self._grid["relative_quaternion"])
    relative_translation = property(lambda self: self._grid["relative_translation"])
    held = property(lambda self: self._grid["held"])
    task = property(lambda self: self._grid["task"])
    task_weights = property(lambda self: self._grid["task_weights"])
    slip_deg = property(lambda self: self._grid["slip_deg"])
