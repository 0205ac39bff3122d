"""The synthetic surgeon: physics, device streams, determinism, the Dataset."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from handtool.datasets import (
    TOOL_EULER_SEQ,
    simulate_session,
)
from handtool.rotations import angle_difference, geodesic_angle


def _rot(q):
    return Rotation.from_quat(np.asarray(q), scalar_first=True)


@pytest.fixture(scope="module")
def session():
    return simulate_session(duration_s=20.0, random_state=7)


# ---------------------------------------------------------------- kinematics
def test_joint_angles_recovered_from_truth_segments(session):
    truth = session.truth
    model = session.hand_model
    rots = [_rot(truth.segment_quaternions[:, i]) for i in range(model.n_sensors)]
    recovered = model.joint_angles(rots)
    assert np.abs(angle_difference(recovered, truth.joint_angles)).max() < 1e-6


def test_joints_stay_in_physiological_ranges(session):
    lo, hi = session.hand_model.joint_ranges.T
    a = session.truth.joint_angles
    assert np.all(a > lo) and np.all(a < hi)
    # and they move: the fingers are not frozen
    assert np.all(a[session.truth.held].std(axis=0) > 0.5)


def test_static_pose_is_all_zero_then_moves(session):
    truth = session.truth
    static = truth.t < truth.static_pose_s
    assert static.any()
    assert np.all(truth.joint_angles[static] == 0.0)
    assert not truth.held[static].any()
    assert np.all(truth.jaw[static] == 0.0)
    assert np.isnan(truth.tool_angles[static]).all()


def test_tool_relative_pose_is_inverse_wrist_times_tool(session):
    truth = session.truth
    held = truth.held
    wrist = _rot(truth.wrist_quaternion[held])
    tool = _rot(truth.tool_quaternion[held])
    rel = wrist.inv() * tool
    assert np.max(geodesic_angle(rel, _rot(truth.relative_quaternion[held]))) < 1e-6
    p_rel = wrist.inv().apply(
        truth.tool_translation[held] - truth.wrist_translation[held]
    )
    assert np.abs(p_rel - truth.relative_translation[held]).max() < 1e-6
    angles = rel.as_euler(TOOL_EULER_SEQ, degrees=True)
    assert np.abs(angle_difference(angles, truth.tool_angles[held])).max() < 1e-6


def test_jaw_within_0_30_and_used(session):
    jaw = session.truth.jaw
    assert jaw.min() >= 0.0 and jaw.max() <= 30.0
    held = session.truth.held
    assert (jaw[held] < 1.0).mean() > 0.1  # often clamped
    assert jaw[held].max() > 20.0  # and opened wide


def test_truth_evaluate_matches_grid(session):
    truth = session.truth
    idx = np.array([50, 700, 1999])
    at = truth.evaluate(truth.t[idx])
    assert np.allclose(at["joint_angles"], truth.joint_angles[idx])
    assert np.allclose(at["targets"], truth.targets[idx], equal_nan=True)
