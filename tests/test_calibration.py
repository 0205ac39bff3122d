"""Jaw and static-pose calibration: the maths, the files, and capture from an emulated board."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from device_helpers import wait_for_lines
from handtool.calibration import (
    JawCalibration,
    StaticPose,
    calibrate_jaw,
    capture_hx711,
    capture_static_pose,
    fit_jaw_calibration,
    fit_static_pose,
)
from handtool.devices.imu_board import BoardEmulator, IMUBoard
from handtool.exceptions import CalibrationError
from handtool.hand import default_hand_model
from handtool.preprocessing import JointAngles
from handtool.timeseries import Stream

ANGLES = np.array([0.0, 10.0, 20.0, 30.0])


def bridge(angle):
    """A gauge whose counts are monotone but clearly not linear in angle."""
    return 120_000 + 90_000 * (1 - np.exp(-np.asarray(angle) / 12.0))


def samples(rng, n=40, noise=25.0, response=bridge):
    angles = np.repeat(ANGLES, n)
    return np.round(response(angles) + rng.normal(0, noise, angles.size)), angles


# ------------------------------------------------------------------- jaw
def test_jaw_fit_recovers_a_nonlinear_response():
    counts, angles = samples(np.random.default_rng(0))
    jaw = fit_jaw_calibration(counts, angles)
    assert jaw.angles == tuple(ANGLES) and jaw.tare_angle == 0.0
    assert jaw.n_samples == (40,) * 4 and all(10 < s < 40 for s in jaw.spread)
    grid = np.linspace(0, 30, 61)
    est = jaw.apply(bridge(grid))
    assert np.abs(est - grid).max() < 1.0  # PCHIP through 4 points of an exp curve
    assert np.abs(jaw.apply(bridge(ANGLES)) - ANGLES).max() < 0.1
    assert np.all(np.diff(est) > 0)  # monotone
    # A straight line through the ends would be off by several degrees.
    line = np.interp(bridge(grid), bridge(ANGLES[[0, -1]]), ANGLES[[0, -1]])
    assert np.abs(line - grid).max() > 4


def test_jaw_gauge_wired_the_other_way_and_vectorised_apply():
    counts, angles = samples(np.random.default_rng(1), response=lambda a: -bridge(a))
    jaw = fit_jaw_calibration(counts, angles)
    x = -bridge(np.array([[5.0, 15.0], [25.0, np.nan]]))
    out = jaw.apply(x)
    assert out.shape == (2, 2) and np.isnan(out[1, 1])
    np.testing.assert_allclose(out[0], [5.0, 15.0], atol=1.0)
    assert jaw(x[0, 0]) == jaw.apply(x[0, 0])


def test_jaw_extrapolation_and_tare():
    jaw = fit_jaw_calibration(bridge(ANGLES), ANGLES)
    beyond = bridge(np.array([-5.0, 40.0]))
    assert jaw.apply(beyond).tolist() == [0.0, 30.0]
    lin = fit_jaw_calibration(bridge(ANGLES), ANGLES, extrapolate="linear").apply(
        beyond
    )
    assert lin[0] < 0 and lin[1] > 30
    # The bridge drifted by +500 counts: re-tare at rest and read it right again.
    drifted = jaw.tare(bridge(0.0) + 500 + np.zeros(20))
    np.testing.assert_allclose(drifted.apply(bridge(ANGLES) + 500), ANGLES, atol=1e-9)
    assert drifted.meta["previous_offset"] == pytest.approx(bridge(0.0))


@given(
    st.lists(st.integers(50, 5000), min_size=1, max_size=6),
    st.booleans(),
    st.floats(-1e6, 1e6),
)
def test_jaw_any_monotone_steps_fit_exactly_and_monotonically(steps, falling, start):
    angles = np.arange(len(steps) + 1) * 7.5
    counts = start + np.concatenate([[0], np.cumsum(steps)]) * (-1 if falling else 1)
    jaw = fit_jaw_calibration(counts, angles)
    np.testing.assert_allclose(jaw.apply(counts), angles, atol=1e-6)
    dense = np.linspace(counts.min(), counts.max(), 200)
    est = jaw.apply(dense)
    assert np.all(np.diff(est) * (-1 if falling else 1) >= -1e-9)
    assert est.min() >= -1e-9 and est.max() <= angles[-1] + 1e-9


@pytest.mark.parametrize(
    ("counts", "angles", "kwargs", "match"),
    [
        ([1, 2, 3], [0, 10], {}, "counts has 3 samples but angles has 2"),
        ([100, 200], [0, 0], {}, "two angles at least"),
        ([100, np.nan], [0, 10], {}, "NaN"),
        ([100, 2**23 - 1], [0, 10], {}, "saturated"),
        ([100, 300, 200], [0, 10, 20], {}, "not monotone"),
        ([100, 101, 99, 100, 500], [0, 0, 10, 10, 20], {}, "within their noise"),
        ([100, 200], [0, 10], {"tare_angle": 5}, "tare_angle=5"),
        ([100, 200], [0, 10], {"extrapolate": "cubic"}, "extrapolate='cubic'"),
        ([], [], {}, "empty"),
    ],
)
def test_jaw_bad_input_raises_calibration_error(counts, angles, kwargs, match):
    with pytest.raises(CalibrationError, match=match):
        fit_jaw_calibration(counts, angles, **kwargs)


def test_jaw_save_load_and_bad_files(tmp_path):
    counts, angles = samples(np.random.default_rng(2))
    jaw = fit_jaw_calibration(
        counts, angles, tare_angle=10.0, meta={"tool": "castroviejo"}
    )
    path = jaw.save(tmp_path / "jaw.json")
    back = JawCalibration.load(path)
    assert back == jaw
    np.testing.assert_array_equal(back.apply(counts), jaw.apply(counts))
    assert json.loads(path.read_text())["kind"] == "handtool.jaw_calibration"
    (tmp_path / "broken.json").write_text("{not json")
    with pytest.raises(CalibrationError, match="cannot parse"):
        JawCalibration.load(tmp_path / "broken.json")
    data = jaw.to_dict() | {"version": 99}
    (tmp_path / "future.json").write_text(json.dumps(data))
    with pytest.raises(CalibrationError, match="version 99 is not supported"):
        JawCalibration.load(tmp_path / "future.json")
    with pytest.raises(CalibrationError, match="not a 'handtool.jaw_calibration'"):
        JawCalibration.from_dict({"kind": "handtool.static_pose", "version": 1})
    with pytest.raises(CalibrationError, match="not monotone"):
        JawCalibration.from_dict(jaw.to_dict() | {"counts": [1.0, 3.0, 2.0, 4.0]})


# ----------------------------------------------------------- static pose
def noisy_pose(rng, true, n=200, noise_deg=0.8):
    noise = Rotation.from_rotvec(
        rng.normal(0, np.radians(noise_deg), (n, len(true), 3)).reshape(-1, 3)
    )
    rots = Rotation.concatenate([true] * n) * noise
    q = rots.as_quat(scalar_first=True).reshape(n, len(true), 4)
    q[1::2] *= -1.0  # q and -q mixed, as sensors send them
    return q * 1.003  # raw quaternions are not exactly unit length


def test_static_pose_is_a_rotation_mean_not_a_component_mean():
    rng = np.random.default_rng(4)
    true = Rotation.random(12, random_state=5)
    q = noisy_pose(rng, true)
    pose = fit_static_pose(q)
    err = np.degrees(
        (
            Rotation.from_quat(pose.quaternions, scalar_first=True).inv() * true
        ).magnitude()
    )
    assert err.max() < 0.3
    assert pose.n_frames == (200,) * 12 and max(pose.spread_deg) < 3
    assert pose.sensor_names == default_hand_model().sensor_names
    assert pose.reference.shape == (48,) and np.all(pose.quaternions[:, 0] >= 0)
    # Averaging components across the q/-q flips is badly wrong.
    naive = q.mean(axis=0)
    naive_err = np.degrees(
        (
            Rotation.from_quat(
                naive / np.linalg.norm(naive, axis=1, keepdims=True), scalar_first=True
            ).inv()
            * true
        ).magnitude()
    )
    assert naive_err.max() > 10


def test_static_pose_skips_invalid_frames_and_checks_stillness():
    rng = np.random.default_rng(6)
    true = Rotation.random(12, random_state=7)
    q = noisy_pose(rng, true, n=50)
    valid = np.ones((50, 12), bool)
    valid[:, 3] = False
    valid[:45, 5] = False
    q[~valid] = np.nan
    with pytest.raises(CalibrationError, match="'th_metacarpal' has 0 valid frames"):
        fit_static_pose(q, valid)
    q[:, 3] = true[3].as_quat(scalar_first=True)
    valid[:, 3] = True
    pose = fit_static_pose(q, valid, min_frames=5)
    assert pose.n_frames[5] == 5 and pose.n_frames[0] == 50
    flat = fit_static_pose(q.reshape(50, 48), valid, min_frames=5)  # (n, 48) rows too
    np.testing.assert_array_equal(flat.quaternions, pose.quaternions)
    moving = q.copy()
    moving[:, 7] = (
        Rotation.from_euler("y", np.linspace(0, 40, 50)[:, None], degrees=True)
        * true[7]
    ).as_quat(scalar_first=True)
    with pytest.raises(CalibrationError, match="'ff_middle' moved .* deg"):
        fit_static_pose(moving, valid, min_frames=5)
    with pytest.raises(CalibrationError, match=r"shape \(n_frames, 12, 4\)"):
        fit_static_pose(np.ones((10, 11, 4)))


def test_static_pose_files_and_model_order(tmp_path):
    pose = fit_static_pose(
        noisy_pose(np.random.default_rng(8), Rotation.random(12, random_state=9), n=30)
    )
    back = StaticPose.load(pose.save(tmp_path / "pose.json"))
    np.testing.assert_array_equal(back.quaternions, pose.quaternions)
    assert back.sensor_names == pose.sensor_names and back.spread_deg == pose.spread_deg
    np.testing.assert_array_equal(pose.for_model(), pose.reference)
    shuffled = StaticPose(
        quaternions=pose.quaternions[::-1], sensor_names=pose.sensor_names[::-1]
    )
    np.testing.assert_array_equal(shuffled.for_model(), pose.reference)
    data = pose.to_dict() | {"quaternion_order": "xyzw"}
    with pytest.raises(CalibrationError, match="'wxyz'"):
        StaticPose.from_dict(data)
    with pytest.raises(CalibrationError, match="unit"):
        StaticPose(quaternions=np.zeros((12, 4)), sensor_names=pose.sensor_names)


def test_static_pose_zeroes_joint_angles_with_mounting_offsets():
    """The pose this module stores is what JointAngles needs to undo IMU mounting."""
    model = default_hand_model()
    rng = np.random.default_rng(10)
    # Each IMU sits rotated on its segment; the hand's IMU defines the axes.
    mounting = Rotation.random(12, random_state=11).as_quat(scalar_first=True)
    mounting[model.sensor_index(model.axes_sensor)] = [1.0, 0.0, 0.0, 0.0]
    mounting = Rotation.from_quat(mounting, scalar_first=True)

    def measured(angles):
        seg = model.segment_rotations(angles)
        q = [(seg[i] * mounting[i]).as_quat(scalar_first=True) for i in range(12)]
        return np.stack(q, axis=1)

    at_rest = Rotation.from_quat(measured(np.zeros((1, 15)))[0], scalar_first=True)
    rest = noisy_pose(rng, at_rest, n=60, noise_deg=0.05)
    pose = fit_static_pose(rest)
    angles = rng.uniform(-20, 20, (5, 15))
    X = measured(angles).reshape(5, 48)
    est = JointAngles(static_pose=pose.reference).fit(X).transform(X)
    np.testing.assert_allclose(est, angles, atol=0.3)
    raw = JointAngles().fit(X).transform(X)
    assert np.abs(raw - angles).max() > 5


# ---------------------------------------------------- from a live board
def hx_stream(level, n=400, offset=0):
    t = 1_000_000 + np.arange(n) * 2_000
    counts = np.round(level + np.random.default_rng(int(level) % 1000).normal(0, 20, n))
    return Stream(
        "hx711",
        host_ns=t * 1000,
        counter=offset + np.arange(n),
        fields={"counts": counts.astype(np.int32), "device_time_us": t},
    )


def static_imu(n=400, seed=12):
    true = Rotation.random(12, random_state=seed)
    q = np.tile(true.as_quat(scalar_first=True), (n, 1, 1))
    t = 1_000_000 + np.arange(n) * 2_000
    fields = {"quaternion": q, "valid": np.ones((n, 12), bool), "device_time_us": t}
    return Stream("imu", host_ns=t * 1000, counter=np.arange(n), fields=fields), true


def test_calibrate_jaw_and_static_pose_from_an_emulated_board():
    imu, true = static_imu()
    emu = BoardEmulator(imu=imu, hx711=hx_stream(bridge(0.0)), rate_hz=1000.0)
    asked = []

    def prompt(message):
        angle = ANGLES[len(asked)]
        asked.append(message)
        emu.set_streams(hx711=hx_stream(bridge(angle), offset=10_000 * len(asked)))
        time.sleep(0.02)

    with emu.serve_pyserial(), IMUBoard(emu.server.device_url("imu-board")) as board:
        jaw = calibrate_jaw(board, n_samples=20, prompt=prompt)
        pose = capture_static_pose(board, 50)
        rest = capture_hx711(board, 10)
    assert len(asked) == 4 and "Set the jaw to 10 deg" in asked[1]
    np.testing.assert_allclose(jaw.counts, bridge(ANGLES), atol=15)
    assert abs(float(np.median(jaw.apply(rest))) - 30.0) < 0.5  # the jaw was left at 30
    err = np.degrees(
        (
            Rotation.from_quat(pose.quaternions, scalar_first=True).inv() * true
        ).magnitude()
    )
    assert err.max() < 0.05  # Q14 quantisation only
    assert pose.meta["firmware"] == "handtool-emulator 1.0"
    assert jaw.meta["device"].startswith("imu-board+pyserial://")


def test_capture_static_pose_discards_frames_from_before_the_call():
    first, _ = static_imu()
    second, now = static_imu(seed=5)

    def angle_to(pose, true):
        rot = Rotation.from_quat(pose.quaternions, scalar_first=True)
        return np.degrees((rot.inv() * true).magnitude()).max()

    emu = BoardEmulator(imu=first, rate_hz=1000.0)
    with emu.serve_pyserial(), IMUBoard(emu.server.device_url("imu-board")) as board:
        assert board.read(timeout=1.0) is not None
        wait_for_lines(emu, 100)  # frames of the earlier pose wait in the driver
        emu.set_streams(imu=second)  # the operator now holds the static pose
        pose = capture_static_pose(board, 50)
        wait_for_lines(emu, 60)
        emu.set_streams(imu=first)
        stale = capture_static_pose(board, 50, discard_buffered=False)
    assert angle_to(pose, now) < 0.05  # the pose held during the call
    assert angle_to(stale, now) < 0.05  # without discarding: the frames before


def test_capture_reports_a_silent_board():
    emu = BoardEmulator(rate_hz=1000.0, loop=False, imu=static_imu(5)[0])
    with emu.serve_pyserial(), IMUBoard(emu.server.device_url("imu-board")) as board:
        with pytest.raises(CalibrationError, match="is the board streaming"):
            capture_static_pose(board, 50, timeout=0.3)
        with pytest.raises(CalibrationError, match="no new HX711 sample"):
            capture_hx711(board, 5, timeout=0.2)
