"""The synthetic surgeon: simulated hand-tool sessions and datasets.

:func:`simulate_session` produces every device stream of a session (12
BNO055 IMUs and the HX711 jaw gauge on the glove board's clock, the Polaris
wrist and tool markers on the camera's clock) with host receipt times, plus
the noise-free ground truth. :func:`make_hand_tool_dataset` is the quick
path to an ``X, y, groups`` learning problem built from the same physics.

The tool's roll, pitch and yaw are the Euler angles, in degrees, of the tool
marker's orientation relative to the wrist marker, ``inv(P_W) * P_T``, in the
sequence :data:`TOOL_EULER_SEQ` = ``"xyz"``: extrinsic rotations about the
wrist marker's x (roll), y (pitch) and z (yaw) axes, which is the same as
intrinsic z-y'-x'' (``R = Rz(yaw) Ry(pitch) Rx(roll)``); the tool's x axis
runs along its shaft, so roll turns the tool about its shaft. With scipy::

    Rotation.from_quat(q_rel, scalar_first=True).as_euler(TOOL_EULER_SEQ, degrees=True)
"""

from ..dataset import TARGET_NAMES, TOOL_EULER_SEQ, Dataset
from ._hardware import DeviceClock, JawGauge
from ._make import make_hand_tool_dataset
from ._session import SimulatedSession, simulate_session
from ._surgeon import SYNERGY_NAMES, TASKS, Surgeon
from ._truth import SessionTruth

__all__ = [
    "SYNERGY_NAMES",
    "TARGET_NAMES",
    "TASKS",
    "TOOL_EULER_SEQ",
    "Dataset",
    "DeviceClock",
    "JawGauge",
    "SessionTruth",
    "SimulatedSession",
    "Surgeon",
    "make_hand_tool_dataset",
    "simulate_session",
]
