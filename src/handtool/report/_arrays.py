"""study_arrays: the study's inputs (the 15 joint angles) from any data set."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..dataset import Dataset
from ..hand import default_hand_model

__all__ = ["study_arrays"]


def study_arrays(dataset: Dataset) -> tuple[NDArray[np.float64], tuple[str, ...]]:
    """X as the 15 joint angles, whatever the data set holds.

    Joint-angle data sets (15 columns) are returned as they are. A
    quaternion data set (48 columns: w, x, y, z per IMU, scalar first) is
    turned into joint angles session by session with
    :class:`handtool.preprocessing.JointAngles` and that session's static
    pose (:attr:`Dataset.static_poses <handtool.dataset.Dataset.static_poses>`,
    by session name), as ``handtool teleop --pose`` does live. Raw
    quaternions carry each IMU's mounting on its segment, which only the
    static pose removes, so a session without one is an error, unless
    ``meta["calibrated"]`` is True (the mountings are already removed).

    Parameters
    ----------
    dataset : Dataset
        15 joint-angle or 48 quaternion columns.

    Returns
    -------
    X : ndarray of shape (n_samples, 15)
        Joint angles, degrees.
    feature_names : tuple of str
        The joints' names.

    Raises
    ------
    ValueError
        Another number of columns, or raw quaternions of a session with no
        static pose.

    Examples
    --------
    >>> from handtool.datasets import make_hand_tool_dataset
    >>> raw = make_hand_tool_dataset(n_sessions=2, duration_s=2.0, random_state=0,
    ...                              representation="quaternions", calibrated=False)
    >>> X, names = study_arrays(raw)  # each session with its own static pose
    >>> X.shape, names[:2]
    ((120, 15), ('ff_j1', 'ff_j2'))
    >>> del raw.meta["static_pose"]
    >>> study_arrays(raw)
    Traceback (most recent call last):
    ...
    ValueError: the quaternion data set has no static pose for session(s) [...]: raw IMU ...
    """
    model = default_hand_model()
    n_cols = dataset.X.shape[1]
    if n_cols == model.n_joints:
        return dataset.X, dataset.feature_names
    if n_cols != 4 * model.n_sensors:
        raise ValueError(
            f"the data set has {n_cols} feature columns; the study needs the "
            f"{model.n_joints} joint angles or the {4 * model.n_sensors} IMU quaternion "
            "columns (w, x, y, z per sensor)."
        )
    from ..preprocessing import JointAngles

    poses = dataset.static_poses
    names = dataset.session_names
    present = np.unique(dataset.groups)
    missing = [names[g] for g in present if names[g] not in poses]
    if missing and not dataset.meta.get("calibrated"):
        raise ValueError(
            f"the quaternion data set has no static pose for session(s) {missing!r}: "
            "raw IMU quaternions give joint angles only with each session's static "
            "pose (without it they keep every IMU's mounting offset, degrees of "
            "error, and training would disagree with 'handtool teleop --pose'). "
            "Record with a static pose ('handtool calibrate pose', then 'handtool "
            "record --calibration pose.json'), give one to 'handtool align --pose', "
            "or store it in meta['static_poses'][session name]; if the quaternions "
            "are already calibrated, set meta['calibrated'] = True."
        )
    X = np.empty((len(dataset), model.n_joints))
    for g in present:
        rows = dataset.groups == g
        X[rows] = JointAngles(static_pose=poses.get(names[g])).fit_transform(
            dataset.X[rows]
        )
    return X, model.joint_names
