"""The hand model: IMU sites, the kinematic tree and the joint definitions.

A :class:`HandModel` says where the glove's IMUs sit, which segment hangs
from which (the kinematic tree), and how each joint angle is read from the
rotation between two neighbouring segments. The default model,
:func:`default_hand_model`, is the 12-IMU glove of the original study with
its 15 joints in the study's order (Shadow-hand names, j1 the most distal)::

    ff_j1 ff_j2 ff_j3 ff_j4 mf_j1 mf_j2 mf_j3 mf_j4
    th_j1 th_j2 th_j3 th_j4 th_j5 wr_j1 wr_j2

Segment frames (after the static-pose calibration, see
:class:`handtool.preprocessing.JointAngles`) follow one convention on every
segment: x points distally along the segment, z out of the back of the hand
(dorsal), y completes a right-handed frame. Flexion is a positive rotation
about y (the fingertip moves towards the palm), abduction/deviation a
rotation about z. Joint rotations are decomposed flexion first, abduction in
the middle slot (intrinsic ``"YZX"``, the ISB recommendation), so gimbal
lock only happens at +-90 degrees of abduction.

:attr:`HandModel.kinematic_plan` is the tree compiled for kinematics (a
read-only :class:`KinematicPlan`): what the joint angles, the simulator and
the steppers loop over.

A user with a different glove describes it in a TOML or JSON file and loads
it with :meth:`HandModel.load`.
"""

from ._default import default_hand_model
from ._model import HandModel, Joint, Sensor
from ._plan import Edge, EdgeGroup, KinematicPlan

__all__ = [
    "Edge",
    "EdgeGroup",
    "HandModel",
    "Joint",
    "KinematicPlan",
    "Sensor",
    "default_hand_model",
]
