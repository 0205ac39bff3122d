"""Calibrations of the glove board: the tool's jaw gauge and the glove's static pose.

Jaw
    The needle holder's strain gauges give HX711 counts that change with the
    jaw angle. :func:`fit_jaw_calibration` takes counts recorded at known
    angles (e.g. 0, 10, 20 and 30 degrees), keeps a tare (the counts at the
    rest angle) and fits a monotone curve through the median counts of each
    angle (PCHIP: exact at the calibration points, monotone between them,
    not forced to be linear). :meth:`JawCalibration.apply` turns counts into
    degrees, vectorised; :meth:`JawCalibration.tare` re-zeroes it when the
    bridge has drifted between sessions.

Static pose
    With the hand flat, fingers extended and together and the wrist
    neutral, every joint should read zero. :func:`fit_static_pose` averages
    each sensor's quaternions over the capture with
    :meth:`scipy.spatial.transform.Rotation.mean` (never component-wise) and
    checks that the hand held still; the result's
    :attr:`StaticPose.reference` is the ``static_pose`` that
    :class:`handtool.preprocessing.JointAngles` takes, and
    :func:`static_pose_reference` turns a pose in any accepted form (the
    object, its dict, an array) into that reference for a hand model.

Both are saved to and loaded from small JSON files, and have functions the
command line calls with an open board (:func:`calibrate_jaw`,
:func:`capture_static_pose`). Both can run hands-free, for an operator with
no hand to spare for a key: the jaw angle held still for two seconds at a new
level (:func:`capture_held_counts`), the glove held still
(:func:`wait_for_still_frames`). Quaternions are (w, x, y, z), scalar first.
"""

from ._capture import (
    calibrate_jaw,
    capture_frames,
    capture_held_counts,
    capture_hx711,
    capture_static_pose,
    wait_for_still_frames,
)
from ._jaw import JawCalibration, fit_jaw_calibration
from ._pose import StaticPose, fit_static_pose, static_pose_reference

__all__ = [
    "JawCalibration",
    "StaticPose",
    "calibrate_jaw",
    "capture_frames",
    "capture_held_counts",
    "capture_hx711",
    "capture_static_pose",
    "fit_jaw_calibration",
    "fit_static_pose",
    "static_pose_reference",
    "wait_for_still_frames",
]
