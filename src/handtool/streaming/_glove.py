"""make_glove_stepper: a joint-angle model stepped on the glove's raw frames."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..calibration import static_pose_reference
from ._core import Stepper, make_stepper

__all__ = ["make_glove_stepper"]


def make_glove_stepper(
    model: Any,
    *,
    static_pose: Any = None,
    hand_model: Any = None,
    check_input: bool = True,
    allow_fallback: bool = True,
) -> Stepper:
    """A fitted model as one step per glove frame: 48 quaternion columns in.

    The glove board gives each frame as 12 quaternions (w, x, y, z per IMU,
    scalar first, in the hand model's sensor order); a model trained on the
    15 joint angles (``handtool train``, or :func:`make_study_pipeline
    <handtool.estimators.make_study_pipeline>` on joint-angle data) gets
    :class:`~handtool.preprocessing.JointAngles` with this session's static
    pose put in front, so one ``step(frame.quaternions.reshape(-1))`` is one
    command, as ``handtool teleop`` runs it. A model that already takes the
    48 quaternion columns (its Pipeline starts with ``JointAngles``) is
    stepped as it is.

    Parameters
    ----------
    model : fitted estimator
        Takes the hand model's joint angles (15 columns) or its quaternion
        columns (48).
    static_pose : StaticPose, its dict, array of shape (48,) or None, default=None
        This session's static-pose calibration (``StaticPose.load("pose.json")``
        from ``handtool calibrate pose``), for a joint-angle model. ``None``
        takes every IMU as aligned with its segment.
    hand_model : HandModel or None, default=None
        The glove's model (:func:`handtool.hand.default_hand_model`).
    check_input, allow_fallback : bool, default=True
        See :func:`make_stepper`.

    Returns
    -------
    stepper : Stepper
        ``n_features_in_`` is 48 (4 per IMU).

    Raises
    ------
    ValueError
        The model takes another number of columns, or a static pose is given
        for a model that takes quaternions (its own ``JointAngles`` holds its
        calibration).

    Examples
    --------
    >>> import numpy as np
    >>> from sklearn.linear_model import Ridge
    >>> from handtool.hand import default_hand_model
    >>> from handtool.streaming import make_glove_stepper
    >>> hand = default_hand_model()
    >>> rng = np.random.default_rng(0)
    >>> angles = rng.uniform(0, 30, size=(50, 15))
    >>> model = Ridge().fit(angles, angles[:, :4])
    >>> stepper = make_glove_stepper(model)
    >>> frame = hand.segment_quaternions(angles[:1]).reshape(-1)
    >>> stepper.n_features_in_, stepper.step(frame).shape
    (48, (4,))
    >>> bool(np.allclose(stepper.step(frame), model.predict(angles[:1])[0]))
    True
    """
    from sklearn.pipeline import Pipeline

    from ..hand import default_hand_model
    from ..preprocessing import JointAngles

    hand = default_hand_model() if hand_model is None else hand_model
    n_in = getattr(model, "n_features_in_", None)
    n_quaternion = 4 * hand.n_sensors
    kwargs = {"check_input": check_input, "allow_fallback": allow_fallback}
    if n_in == n_quaternion:
        if static_pose is not None:
            raise ValueError(
                f"the model takes the {n_quaternion} quaternion columns itself, so its "
                "own JointAngles holds the calibration; pass static_pose=None, or "
                "train the model on joint angles to apply each session's pose."
            )
        return make_stepper(model, **kwargs)
    if n_in != hand.n_joints:
        raise ValueError(
            f"the model takes {n_in!r} columns; a glove stepper needs a model of the "
            f"{hand.n_joints} joint angles or of the {n_quaternion} quaternion columns "
            f"of hand model {hand.name!r}."
        )
    if static_pose is None:
        reference = None
        first = np.tile([1.0, 0.0, 0.0, 0.0], hand.n_sensors)[None]
    else:
        reference = static_pose_reference(static_pose, hand)
        assert reference is not None
        first = reference.reshape(-1, n_quaternion)[:1]
    angles = JointAngles(hand_model=hand, static_pose=reference).fit(first)
    return make_stepper(
        Pipeline([("joint_angles", angles), ("model", model)]), **kwargs
    )
